# %% [markdown]
# # Energy of SuperEvent, the E-S2Feat ANN and its SNN
#
# `energy.profile` runs one forward pass under an operator-level counter and bills every count
# with a CMOS cost table (Horowitz, ISSCC 2014, 45 nm; the unit costs are printed with every
# report below). It reports
# MACs (dense inputs), synaptic operations (spike inputs, known by their origin at a spiking
# neuron), neuron updates, normalisation, softmax and elementwise operations per layer. This
# notebook shows
#
# 1. per-layer energy of `superevent`, `ann` and `snn`;
# 2. the two spike conventions (`count`: a spike of count k costs |k| ACs; `bitplane`: popcount(|k|)
#    ACs plus shift-adds) and the cost presets;
# 3. how energy scales with resolution;
# 4. the paper's table beside ours, with linear-only energy (`include="linear"`, the usual
#    $E = E_{MAC}\cdot\mathrm{MACs} + E_{AC}\cdot\mathrm{SOPs}$ recipe) and all-category energy,
#    and the operation counts behind every mJ figure.
#
# The networks carry the library's default, **the shipped weights** (the trained E-S2Feat ANN,
# converted and calibrated on the sample for the SNN): the same networks `neurofeat energy`
# profiles, so the SNN/ANN ratio printed below is the CLI's for the same input
# (`neurofeat energy --model snn --resolution 160x240 --compare ann`). No SuperEvent weights
# ship, so SuperEvent has seeded random ones (its operation counts do not depend on them).

# %%
import numpy as np
import pandas as pd
import torch
from IPython.display import Markdown, display
from nbsetup import Figure, ran_for, show  # Agg backend, one torch thread, the notebook's clock

import energy
from neurofeat.input.sample import load_sample
from neurofeat.workflows import load_model

# The paper's energy table (E-S2Feat, Sec. IV), "at 480x640", fp32 45 nm.
PAPER_MJ = {"superevent": 7.50, "ann": 12.02, "snn": 2.52}
PAPER_PARAMS_ANN = 2.39e6  # "2.39 M parameters" (paper, Sec. IV)
LABELS = {"superevent": "SuperEvent", "ann": "E-S2Feat ANN", "snn": "E-S2Feat SNN"}
print(pd.Series(PAPER_MJ, name="paper (mJ)").to_string())
print(f"paper: E-S2Feat has {PAPER_PARAMS_ANN / 1e6:.2f} M parameters")

RES = (160, 240)
rec = load_sample()
t_ref = rec.reference_times(1)[0]  # the surface `neurofeat energy` profiles
x = torch.from_numpy(rec.surface(t_ref, RES))[None]
models = {
    "superevent": load_model("superevent"),  # no SuperEvent weights ship: seeded random
    "ann": load_model("ann"),
    "snn": load_model("snn", recording=rec, resolution=RES),
}
for name, prepared in models.items():
    print(f"{name:10s} {prepared.params:>9,} parameters; {prepared.weights}")
print("snn calibration:", models["snn"].calibration)
print("input:", tuple(x.shape), f"MCTS at t_ref = {t_ref} us")

# %% [markdown]
# ## 1. Per-layer energy at 160x240
#
# One profile per network with all compute categories billed (`include=None`), fp32 45 nm, the
# `bitplane` convention (the library default). `EnergyReport.recost` re-bills the same counts with
# other categories or presets without running the network again.

# %%
reports = {name: energy.profile(p.model, x) for name, p in models.items()}
for report in reports.values():
    print(report.summary(), end="\n\n")


# %%
def linear_counts(report):
    # The counts behind the linear-only energy: dense MACs and accumulations of linear layers.
    lin = report.layers[report.layers["category"] == "linear"]
    return {
        "linear MACs": int(lin["macs"].sum()),
        "linear synops": int(lin["synops"].sum()),
        "linear shift-adds": int(lin["shift_adds"].sum()),
        "linear bias adds": int(lin["bias_adds"].sum()),
    }


def part(name):
    return name.split(".")[0]


rows = []
for name, report in reports.items():
    by_layer = report.by_layer()
    by_part = by_layer.groupby(by_layer["name"].map(part), sort=False)["energy_pj"].sum()
    rows.append({"model": name, **(by_part * 1e-9).round(4).to_dict()})
parts = pd.DataFrame(rows).set_index("model").fillna(0.0)
parts["total"] = parts.sum(axis=1)
print("energy per part (mJ, all categories, fp32 45 nm, bitplane):")
print(parts.to_string())

# %%
comparison = energy.compare(reports["ann"], reports["snn"], labels=("ANN", "SNN"))
show(energy.plot_energy(comparison, top=25))
show(energy.plot_energy(reports["superevent"], top=12))

# %%
snn_layers = reports["snn"].layers
snn_linear = snn_layers[snn_layers["category"] == "linear"]
mac_pj = snn_linear["macs"].sum() * reports["snn"].costs.e_mac_pj
dense_share = mac_pj / snn_linear["energy_pj"].sum()
kind = snn_linear["input_kind"].str.split("[").str[0]
kind = kind.where(~snn_linear["input_kind"].str.contains(r"\+dense"), "mixed")
kinds = snn_linear.assign(kind=kind)
print("SNN linear ops by input kind (spike = fed by a spiking neuron; mixed = spikes")
print("concatenated with dense values, whose dense channels are MACs):")
print(kinds.groupby("kind")[["macs", "synops", "shift_adds", "energy_pj"]].sum().to_string())
print("\nthe SNN's most expensive linear ops and what feeds them:")
top_ops = snn_linear.sort_values("energy_pj", ascending=False).head(8)
print(top_ops[["name", "op", "input_kind", "macs", "synops", "energy_pj"]].to_string(index=False))
fire = reports["snn"].firing
fpn_out = fire[fire["name"].str.startswith("fpn.")].iloc[-1]  # the last FPN site = its output
sem = parts.loc["ann", ["semantic_head", "semantic_attention", "semantic_fusion"]].sum()
print(
    f"\nFPN output site {fpn_out['name']}: counts [{fpn_out['count_min']}, "
    f"{fpn_out['count_max']}], fired fraction {fpn_out['fired_fraction']:.5f}"
)
top = top_ops.iloc[0]
display(
    Markdown(
        f"The SNN costs {comparison.energy_ratio:.3f} of the ANN's energy at this size. "
        f"{dense_share:.1%} of its linear energy is still dense MACs, in the ops whose input is "
        f"not a spike tensor (input kind `dense`: convolutions such as the stem on the MCTS "
        f"input and the downsampling convolutions after LayerNorm; `dense x dense`: matrix "
        f"products with a dense input, i.e. the qkv and MLP-in layers after LayerNorm and the "
        f"attention products) and in the dense channels of mixed inputs (the semantic fusion "
        f"convolution reads spikes concatenated with the dense attention-weighted "
        f"descriptors). Its most expensive op is `{top['name']}` ({top['op']}, "
        f"{top['energy_pj'] * 1e-6:.1f} µJ, {int(top['macs']):,} MACs, input {top['input_kind']}). "
        f"The semantic branch alone costs {sem:.3f} mJ in the ANN. The FPN output site "
        f"`{fpn_out['name']}` fired on {fpn_out['fired_fraction']:.3%} of its elements."
    )
)

# %% [markdown]
# ## 2. Conventions and cost presets
#
# The SNN is profiled a second time with `convention="count"`. The ANNs have no spike inputs, so
# both conventions give them the same counts (checked below for the E-S2Feat ANN). Then every
# report is re-billed with each Horowitz preset, linear-only and all categories.

# %%
snn_count = energy.profile(models["snn"].model, x, convention="count")
ann_count = energy.profile(models["ann"].model, x, convention="count")
assert ann_count.totals == reports["ann"].totals  # no spikes: conventions agree
runs = {
    "superevent": reports["superevent"],
    "ann": reports["ann"],
    "snn (bitplane)": reports["snn"],
    "snn (count)": snn_count,
}
presets = ["fp32-45nm", "fp16-45nm", "int32-45nm", "int8-45nm"]
rows = []
for label, report in runs.items():
    for preset in presets:
        rows.append(
            {
                "model": label,
                "preset": preset,
                "linear only (mJ)": report.recost(preset, include="linear").energy_mj,
                "all categories (mJ)": report.recost(preset).energy_mj,
            }
        )
preset_table = pd.DataFrame(rows)
lin = preset_table.pivot(index="model", columns="preset", values="linear only (mJ)")[presets]
print("linear only (mJ):")
print(lin.to_string(float_format=lambda v: f"{v:.4f}"))
print("\nSNN / ANN, linear only:")
print(
    (lin.loc[["snn (bitplane)", "snn (count)"]] / lin.loc["ann"]).to_string(
        float_format=lambda v: f"{v:.3f}"
    )
)
counts = pd.DataFrame({label: linear_counts(r) for label, r in runs.items()}).T
print("\ncounts behind the linear-only figures:")
print(counts.to_string())

# %%
ratio = lin.loc[["snn (bitplane)", "snn (count)"]] / lin.loc["ann"]
c = counts.loc["snn (count)"]
b = counts.loc["snn (bitplane)"]
display(
    Markdown(
        f"Under `count` the SNN bills {c['linear synops']:,} synaptic operations, under "
        f"`bitplane` {b['linear synops']:,} plus {b['linear shift-adds']:,} shift-adds "
        f"({(b['linear synops'] + b['linear shift-adds']) / c['linear synops']:.2f} of the "
        f"count-convention ACs); the dense MACs ({c['linear MACs']:,}) are the same. The "
        f"SNN/ANN ratio depends on the preset because the AC/MAC cost ratio does: fp32 "
        f"{ratio.loc['snn (bitplane)', 'fp32-45nm']:.3f}, int8 "
        f"{ratio.loc['snn (bitplane)', 'int8-45nm']:.3f}, int32 "
        f"{ratio.loc['snn (bitplane)', 'int32-45nm']:.3f} (bitplane, linear only)."
    )
)

# %% [markdown]
# ## 3. Scaling with resolution
#
# The three networks at 80x120, 160x240 and 480x640 (centre crops of the same sample surface;
# the SNN keeps the bounds calibrated at 160x240, bitplane convention), linear only, fp32 45 nm.
# Every layer is convolutional or windowed (5x5 partitions), so SuperEvent's MACs grow exactly
# with the pixel count, and the E-S2Feat ANN's almost (the fully connected layers of its SE channel
# attention run once per image); the SNN's synaptic operations follow the events in the crop.

# %%
RESOLUTIONS = [(80, 120), (160, 240), (480, 640)]
rows = []
scaling_reports = {}
for res in RESOLUTIONS:
    xr = torch.from_numpy(rec.surface(t_ref, res))[None]
    for name, prepared in models.items():
        report = reports[name] if res == RES else energy.profile(prepared.model, xr)
        scaling_reports[(name, res)] = report
        lin_report = report.recost(include="linear")
        rows.append(
            {
                "model": name,
                "resolution": f"{res[0]}x{res[1]}",
                "pixels": res[0] * res[1],
                **linear_counts(report),
                "linear only (mJ)": lin_report.energy_mj,
                "all categories (mJ)": report.energy_mj,
            }
        )
scaling = pd.DataFrame(rows)
scaling["linear MACs per pixel"] = scaling["linear MACs"] / scaling["pixels"]
print(scaling.drop(columns=["linear shift-adds", "linear bias adds"]).to_string(index=False))

# %%
fig = Figure(figsize=(7, 4.2))
ax = fig.add_subplot()
for name, g in scaling.groupby("model", sort=False):
    ax.loglog(g["pixels"], g["linear only (mJ)"], "o-", label=f"{LABELS[name]} (ours)")
for name, value in PAPER_MJ.items():
    ax.plot([480 * 640], [value], "x", ms=9, mew=2, label=f"{LABELS[name]}, paper 'at 480x640'")
ax.set_xlabel("input pixels (H x W)")
ax.set_ylabel("linear-only energy per frame (mJ, fp32 45 nm)")
ax.set_title("Energy against resolution")
ax.legend(fontsize=7)
ax.grid(True, which="both", alpha=0.3)
show(fig)
s = scaling.set_index(["model", "resolution"])
grow = (
    s.loc[("superevent", "480x640"), "linear MACs"]
    / s.loc[("superevent", "160x240"), "linear MACs"]
)
snn_grow = (
    s.loc[("snn", "480x640"), "linear only (mJ)"] / s.loc[("snn", "160x240"), "linear only (mJ)"]
)
display(
    Markdown(
        f"From 160x240 to 480x640 the pixel count grows {480 * 640 / (160 * 240):.0f}x; "
        f"SuperEvent's linear MACs grow {grow:.3f}x (MACs per pixel "
        f"{s.loc[('superevent', '160x240'), 'linear MACs per pixel']:,.0f} at both sizes) and "
        f"the SNN's linear energy {snn_grow:.2f}x."
    )
)

# %% [markdown]
# ## 4. The paper's table beside ours
#
# The paper reports SuperEvent 7.50 mJ, E-S2Feat ANN 12.02 mJ and SNN 2.52 mJ "at 480x640"
# (printed in the first code cell). Our figures at both 160x240 and 480x640, linear-only and all
# categories, both conventions for the SNN, each with the counts it is made of (fp32 45 nm:
# 4.6 pJ per MAC, 0.9 pJ per AC).

# %%
snn_count_640 = energy.profile(
    models["snn"].model, torch.from_numpy(rec.surface(t_ref, (480, 640)))[None], convention="count"
)
entries = {}
for res in [(160, 240), (480, 640)]:
    for name in models:
        entries[(name, "bitplane" if name == "snn" else "-", res)] = scaling_reports[(name, res)]
entries[("snn", "count", (160, 240))] = snn_count
entries[("snn", "count", (480, 640))] = snn_count_640
rows = []
for (name, convention, res), report in entries.items():
    lin_report = report.recost(include="linear")
    t = lin_report.totals
    rows.append(
        {
            "model": LABELS[name],
            "convention": convention,
            "resolution": f"{res[0]}x{res[1]}",
            "paper (mJ)": PAPER_MJ[name],
            "ours linear (mJ)": lin_report.energy_mj,
            "ours all (mJ)": report.energy_mj,
            "linear MACs": linear_counts(report)["linear MACs"],
            "linear ACs": int(
                sum(
                    linear_counts(report)[k]
                    for k in ("linear synops", "linear shift-adds", "linear bias adds")
                )
            ),
            "MAC pJ": lin_report.costs.e_mac_pj,
            "AC pJ": lin_report.costs.e_ac_pj,
        }
    )
order = {label: i for i, label in enumerate(LABELS.values())}
paper_table = pd.DataFrame(rows).sort_values(
    ["resolution", "model", "convention"], key=lambda c: c.map(order) if c.name == "model" else c
)
print(paper_table.to_string(index=False, float_format=lambda v: f"{v:.4f}"))
# The linear-only figure is exactly the counts times the unit costs:
check = (
    paper_table["linear MACs"] * paper_table["MAC pJ"]
    + paper_table["linear ACs"] * paper_table["AC pJ"]
)
assert np.allclose(check * 1e-9, paper_table["ours linear (mJ)"], rtol=1e-9)

# %%
row = paper_table.set_index(["model", "convention", "resolution"])["ours linear (mJ)"]
macs = paper_table.set_index(["model", "convention", "resolution"])["linear MACs"]
se_160, se_640 = row[("SuperEvent", "-", "160x240")], row[("SuperEvent", "-", "480x640")]
ann_160, ann_640 = row[("E-S2Feat ANN", "-", "160x240")], row[("E-S2Feat ANN", "-", "480x640")]
snn_160 = row[("E-S2Feat SNN", "bitplane", "160x240")]
snn_640 = row[("E-S2Feat SNN", "bitplane", "480x640")]
snn_640_count = row[("E-S2Feat SNN", "count", "480x640")]
ann_macs_160 = macs[("E-S2Feat ANN", "-", "160x240")]
display(
    Markdown(
        f"**SuperEvent.** Our linear-only figure at 160x240 is {se_160:.2f} mJ = "
        f"{macs[('SuperEvent', '-', '160x240')] / 1e9:.3f} GMAC x 4.6 pJ (plus "
        f"{(se_160 - macs[('SuperEvent', '-', '160x240')] * 4.6e-9):.3f} mJ of bias adds), the "
        f"paper's {PAPER_MJ['superevent']:.2f} mJ to "
        f"{abs(se_160 / PAPER_MJ['superevent'] - 1):.2%}. At 480x640 the same network costs "
        f"{se_640:.2f} mJ ({macs[('SuperEvent', '-', '480x640')] / 1e9:.2f} GMAC), "
        f"{se_640 / PAPER_MJ['superevent']:.1f}x the paper's figure: the paper's 7.50 mJ is the "
        f"160x240 cost (the ECD crop), not 480x640.\n\n"
        f"**E-S2Feat ANN.** Ours costs {ann_160:.2f} mJ at 160x240 and {ann_640:.2f} mJ at "
        f"480x640, {ann_160 / se_160:.3f}x SuperEvent; the paper's ratio is "
        f"{PAPER_MJ['ann'] / PAPER_MJ['superevent']:.3f}x ({PAPER_MJ['ann']:.2f} mJ, which "
        f"matches neither of our sizes: {PAPER_MJ['ann'] / ann_160:.3f}x our 160x240 figure). "
        f"E-S2Feat is SuperEvent plus the semantic branch, so the difference lies in that "
        f"branch: ours adds {ann_160 - se_160:.2f} mJ, the paper's "
        f"{PAPER_MJ['ann'] - PAPER_MJ['superevent']:.2f} mJ. "
        f"The paper does not give the branch's layer sizes; ours were chosen to match its "
        f"parameter count ({models['ann'].params:,} against {PAPER_PARAMS_ANN / 1e6:.2f} M), "
        f"which fixes weights, not the resolution each layer runs at.\n\n"
        f"**E-S2Feat SNN.** Ours costs {snn_160:.2f} mJ at 160x240 and {snn_640:.2f} mJ at "
        f"480x640 (bitplane; {snn_640_count:.2f} mJ under count), i.e. "
        f"{snn_160 / ann_160:.3f} of our ANN against the paper's "
        f"{PAPER_MJ['snn'] / PAPER_MJ['ann']:.3f}. Most of our SNN's energy is dense MACs that "
        f"no spiking neuron feeds (section 1). The paper's ratio is close to billing the ANN's "
        f"operations at AC instead of MAC cost: our ANN's {ann_macs_160 / 1e9:.3f} GMAC at "
        f"160x240 x 0.9 pJ = {ann_macs_160 * 0.9e-9:.2f} mJ, and the paper's ANN figure x "
        f"0.9 / 4.6 = {PAPER_MJ['ann'] * 0.9 / 4.6:.2f} mJ against its "
        f"{PAPER_MJ['snn']:.2f} mJ. That is a reading of the numbers, not the paper's stated "
        f"method; our counts bill each operation by what actually feeds it."
    )
)

# %%
print(ran_for())
