# %% [markdown]
# # MSF quantisation error against the number of branches D
#
# The MSF neuron (paper Sec. III-B-1) replaces ReLU by an integer spike count
# $n_D(x) = \mathrm{clip}(\lfloor x/\Delta + 1/2 \rfloor, 0, D)$ (Eq. 1) with step
# $\Delta = x_{max}/D$, and outputs $\hat x_D = \Delta\, n_D(x)$ (Eq. 2). Eq. (3) bounds its error
# by $|\hat x_D - x| \le \Delta/2 = x_{max}/(2D)$ on $[0, x_{max}]$. This notebook measures
#
# 1. the maximum and RMS error against D (1 to 64) for uniform inputs, with the bound drawn over it;
# 2. the saturation error beyond $x_{max}$, which the bound does not cover;
# 3. the same errors for the activations recorded at the network's ReLU (MSF) sites on the shipped
#    sample recording;
# 4. the effect of D on the network's outputs (keypoint probability and descriptors, SNN against
#    the ANN it was converted from) and on energy (levels and bit-planes grow with D).
#
# Everything is computed with the library: `neurons.functional.msf_reconstruct` (Eq. 1-2),
# `neurofeat.workflows.load_model` (conversion and calibration), `neurons.convert`,
# `energy.profile`.
#
# > **Not the CLI's network: seeded random weights.** This notebook asks `load_model` for
# > `weights="random"` (seed 0), where every command and the other notebooks use the shipped
# > trained ANN. Its quantisation-error analysis was written for this random network and its
# > numbers (error floors, energy against D) are *this* network's, not what
# > `neurofeat energy --model snn` prints; section 4 measures how faithfully the SNN reproduces
# > this ANN, not detection quality.

# %%
import pandas as pd
import torch
from IPython.display import Markdown, display
from nbsetup import Figure, ran_for, show  # Agg backend, one torch thread, the notebook's clock
from spikingjelly.activation_based import monitor
from torch import nn

import energy
import neurons
from neurofeat.input.sample import load_sample
from neurofeat.workflows import load_model
from neurons.functional import msf_reconstruct

# %% [markdown]
# ## 1. Uniform inputs
#
# One million inputs drawn uniformly from $[0, x_{max}]$ with $x_{max} = 1$ (errors are then in
# units of $x_{max}$), quantised by Eq. (1)-(2) for every D from 1 to 64. The last two columns
# compare the measured maximum with the bound of Eq. (3) and the measured RMS with
# $\Delta/\sqrt{12}$, the RMS error of a uniform quantiser on uniformly spread inputs.

# %%
X_MAX = 1.0
D_VALUES = list(range(1, 65))
gen = torch.Generator().manual_seed(0)
x_uniform = torch.rand(1_000_000, generator=gen, dtype=torch.float64) * X_MAX

rows = []
for D in D_VALUES:
    step = X_MAX / D
    err = (msf_reconstruct(x_uniform, step, D) - x_uniform).abs()
    rows.append(
        {
            "D": D,
            "step": step,
            "bound x_max/(2D)": X_MAX / (2 * D),
            "max error": err.max().item(),
            "rms error": err.square().mean().sqrt().item(),
        }
    )
uniform = pd.DataFrame(rows)
uniform["max / bound"] = uniform["max error"] / uniform["bound x_max/(2D)"]
uniform["rms / (step/sqrt 12)"] = uniform["rms error"] / (uniform["step"] / 12**0.5)
assert (uniform["max error"] <= uniform["bound x_max/(2D)"] * (1 + 1e-12)).all()
print(uniform[uniform["D"].isin([1, 2, 4, 8, 16, 32, 64])].to_string(index=False))

# %%
fig = Figure(figsize=(6.5, 4))
ax = fig.add_subplot()
ax.loglog(uniform["D"], uniform["max error"], "o", ms=3, label="max |x̂ - x| (measured)")
ax.loglog(uniform["D"], uniform["rms error"], "s", ms=3, label="RMS error (measured)")
ax.loglog(uniform["D"], uniform["bound x_max/(2D)"], "k-", label="bound x_max / (2D), Eq. (3)")
ax.set_xlabel("D (synaptic branches = spike levels - 1)")
ax.set_ylabel("reconstruction error (units of x_max)")
ax.set_title("MSF on uniform inputs in [0, x_max]")
ax.grid(True, which="both", alpha=0.3)
ax.legend()
show(fig)
d32 = uniform.set_index("D").loc[32]
display(
    Markdown(
        f"For every D the maximum error is {uniform['max / bound'].min():.6f} to "
        f"{uniform['max / bound'].max():.6f} times the bound: the bound is tight, never "
        f"exceeded, and falls as 1/D. The RMS "
        f"error is {uniform['rms / (step/sqrt 12)'].min():.3f} to "
        f"{uniform['rms / (step/sqrt 12)'].max():.3f} times step/sqrt(12). At the paper's "
        f"D = 32: max {d32['max error']:.5f}, RMS {d32['rms error']:.5f} of x_max."
    )
)

# %% [markdown]
# ## 2. Saturation beyond $x_{max}$
#
# Eq. (3) holds only on $[0, x_{max}]$: above it the count is clipped at D, so the output stays at
# $x_{max}$ and the error grows as $x - x_{max}$ whatever D is. Inputs below 0 give count 0, which
# is exactly ReLU's output, so they cost nothing.

# %%
x_wide = torch.linspace(-0.25 * X_MAX, 2 * X_MAX, 9001, dtype=torch.float64)
relu = torch.relu(x_wide)
fig = Figure(figsize=(6.5, 4))
ax = fig.add_subplot()
sat_rows = []
for D in (4, 32):
    err = msf_reconstruct(x_wide, X_MAX / D, D) - relu
    ax.plot(x_wide, err, label=f"D = {D}")
    beyond = x_wide > X_MAX
    sat_rows.append(
        {
            "D": D,
            "max |err| on [x_min, x_max]": err[~beyond].abs().max().item(),
            "max |err| beyond x_max": err[beyond].abs().max().item(),
            "err == -(x - x_max) beyond x_max": bool(
                torch.allclose(err[beyond], -(x_wide[beyond] - X_MAX))
            ),
        }
    )
ax.axvline(X_MAX, color="k", ls="--", lw=1, label="x_max")
ax.set_xlabel("input x (units of x_max)")
ax.set_ylabel("x̂ - ReLU(x) (units of x_max)")
ax.set_title("Saturation error beyond the calibrated bound")
ax.legend()
ax.grid(alpha=0.3)
show(fig)
saturation = pd.DataFrame(sat_rows)
print(saturation.to_string(index=False))

# %% [markdown]
# ## 3. Activations recorded at the network's ReLU sites
#
# The E-S2Feat SNN (`load_model("snn", weights="random")`: the seed-0 ANN converted with D = 32
# and calibrated by
# the maximum over 4 MCTS surfaces of the sample recording at 160x240) has MSF neurons at the
# ReLU sites of the detector, descriptor and semantic heads. Each site's $x_{max}$ is the largest
# ANN activation seen during calibration.
#
# **How the distributions are recorded:** SpikingJelly's `monitor.InputMonitor` on every
# `neurons.MSFNode` of the calibrated SNN keeps the tensor that enters the neuron (the
# membrane input, i.e. the value the ANN's ReLU would receive) while the SNN runs on a
# *held-out* surface of the same recording (a reference time between two calibration times), so
# inputs above the calibrated $x_{max}$ are possible.

# %%
RESOLUTION = (160, 240)  # height x width; the MSF bounds are per site, independent of size
rec = load_sample()
snn = load_model("snn", recording=rec, resolution=RESOLUTION, weights="random")  # D=32, gamma=0.1
ann = load_model("ann", weights="random")  # the same seed: the ANN the SNN came from
calibration_times = rec.reference_times(4)  # the surfaces load_model calibrated on
t_held_out = rec.reference_times(3)[1]  # half-way between two calibration times
assert t_held_out not in calibration_times
x_eval = torch.from_numpy(rec.surface(t_held_out, RESOLUTION))[None]
print("weights:    ", snn.weights)
print("calibration:", snn.calibration)
print("calibration times (us):", calibration_times)
print("held-out time (us):    ", t_held_out, "-> input", tuple(x_eval.shape))


# %%
def record_msf_inputs(model, x):
    """Run ``model`` on ``x``; return {site: flattened MSF input}, {site: x_max}, outputs, with
    SpikingJelly's ``InputMonitor`` on every ``neurons.MSFNode``."""
    sites = dict(
        (n, m) for n, m in neurons.multilevel_nodes(model) if isinstance(m, neurons.MSFNode)
    )
    with (
        monitor.InputMonitor(
            model, neurons.MSFNode, lambda v: v.detach().flatten().double()
        ) as inputs,
        torch.no_grad(),
    ):
        out = model(x)
        ran = sorted(sites, key=lambda n: inputs.name_records_index[n][-1])  # as they ran
        recorded = {name: inputs[name][-1] for name in ran}
    return recorded, {name: node.x_max for name, node in sites.items()}, out


recorded, x_max_site, out_snn32 = record_msf_inputs(snn.model, x_eval)
site_rows = []
for name, x in recorded.items():
    xm = x_max_site[name]
    site_rows.append(
        {
            "site": name,
            "elements": x.numel(),
            "x_max": xm,
            "step (D=32)": xm / 32,
            "x <= 0": (x <= 0).double().mean().item(),
            "elements > x_max": int((x > xm).sum()),
            "max x / x_max": (x.max() / xm).item(),
            "median x / x_max (x > 0)": (x[x > 0].median() / xm).item(),
        }
    )
sites = pd.DataFrame(site_rows)
print(sites.to_string(index=False, float_format=lambda v: f"{v:.4g}"))

# %%
fig = Figure(figsize=(12, 5.5))
axes = fig.subplots(2, 4).ravel()
for ax, (name, x) in zip(axes, recorded.items(), strict=False):
    xm = x_max_site[name]
    ax.hist((x[x > 0] / xm).numpy(), bins=60, color="tab:blue")
    ax.axvline(1.0, color="k", ls="--", lw=1)
    ax.set_yscale("log")
    ax.set_title(name, fontsize=8)
    ax.set_xlabel("MSF input / x_max (x > 0)", fontsize=8)
    ax.set_ylabel("elements", fontsize=8)
axes[-1].axis("off")
fig.suptitle("Positive MSF inputs at the ReLU sites (held-out surface); dashed: x_max")
fig.tight_layout()
show(fig)
n_sat = int(sites["elements > x_max"].sum())
display(
    Markdown(
        f"Between {sites['x <= 0'].min():.1%} and {sites['x <= 0'].max():.1%} of the inputs are "
        f"<= 0 (count 0, no error). The positive inputs are far from uniform: their median is "
        f"{sites['median x / x_max (x > 0)'].min():.3f} to "
        f"{sites['median x / x_max (x > 0)'].max():.3f} x_max. {n_sat} of "
        f"{int(sites['elements'].sum()):,} held-out inputs exceed x_max (the largest is "
        f"{sites['max x / x_max'].max():.3f} x_max): on this recording the maxima of the 4 "
        f"calibration surfaces cover the held-out one, so the saturation of section 2 "
        f"{'does not occur' if n_sat == 0 else 'occurs only at the sites listed above'}."
    )
)

# %% [markdown]
# ### Error against D on the recorded inputs
#
# For every site and every D from 1 to 64 the recorded inputs are quantised with the site's
# $x_{max}$ (step $x_{max}/D$) and compared with ReLU, over the inputs ReLU passes ($x > 0$),
# in units of the site's $x_{max}$ (so the bound of Eq. 3 is $1/(2D)$ at every site).

# %%
rows = []
for name, x in recorded.items():
    xm = x_max_site[name]
    pos = x[x > 0]
    for D in D_VALUES:
        err = (msf_reconstruct(pos, xm / D, D) - pos).abs() / xm
        in_range = pos <= xm
        rows.append(
            {
                "site": name,
                "D": D,
                "max err": err.max().item(),
                "max err in range": err[in_range].max().item(),
                "rms err": err.square().mean().sqrt().item(),
            }
        )
per_site = pd.DataFrame(rows)
per_site["bound"] = 1 / (2 * per_site["D"])
assert (per_site["max err in range"] <= per_site["bound"] * (1 + 1e-9)).all()
print(
    per_site[per_site["D"].isin([1, 4, 32, 64])]
    .pivot(index="site", columns="D", values=["rms err", "max err"])
    .to_string(float_format=lambda v: f"{v:.3g}")
)

# %%
fig = Figure(figsize=(7.5, 4.5))
ax = fig.add_subplot()
for i, (name, g) in enumerate(per_site.groupby("site", sort=False)):
    ax.loglog(g["D"], g["rms err"], lw=1, color=f"C{i}", label=f"{name}")
    ax.loglog(g["D"], g["max err"], lw=1, ls=":", color=f"C{i}")
ax.loglog(uniform["D"], uniform["bound x_max/(2D)"], "k-", lw=2, label="bound 1/(2D)")
ax.loglog(uniform["D"], uniform["rms error"], "k--", lw=1.5, label="uniform inputs, RMS")
ax.set_xlabel("D (synaptic branches)")
ax.set_ylabel("|x̂ - ReLU(x)|, x > 0 (units of the site's x_max)")
ax.set_title("Recorded inputs: RMS (solid) and max (dotted) error per site")
ax.grid(True, which="both", alpha=0.3)
ax.legend(fontsize=7)
show(fig)
at32 = per_site[per_site["D"] == 32].set_index("site")
ratio = at32["rms err"] / uniform.set_index("D").loc[32, "rms error"]
max_ratio = (per_site["max err"] / per_site["bound"]).max()
display(
    Markdown(
        f"Every site stays under the bound (largest max error / bound over all sites and D: "
        f"{max_ratio:.4f}). At D = 32 the RMS error is {ratio.min():.2f} to {ratio.max():.2f} "
        f"times the uniform-input RMS: step/sqrt(12) predicts it although the inputs are far "
        f"from uniform, because within one step of width x_max/D they are spread almost evenly."
    )
)

# %% [markdown]
# ## 4. Effect of D on the network's outputs and energy
#
# The calibrated bounds do not depend on D (calibration runs every site as its ANN activation), so
# an SNN with another D is obtained exactly by swapping each MSF neuron for one with the same
# $x_{max}$ and a different D: `neurons.convert(snn, {neurons.MSFNode: lambda m:
# neurons.MSFNode(D=D, x_max=m.x_max)})`. Two variants are compared with the ANN on the held-out
# surface:
#
# * **full SNN**: spiking GELU and SiLU (gamma = 0.1) stay in place, only D changes;
# * **MSF only**: the ANN with only its ReLUs converted (`neurons.convert(ann, {nn.GELU: None,
#   nn.SiLU: None}, D=D)`, bounds copied from the calibrated SNN), which isolates the error that D
#   controls from the floor that the spiking GELU / SiLU set.
#
# Keypoint probability: mean and maximum absolute difference of the full-resolution probability
# map, and the relative L1 error. Descriptors: cosine similarity per pixel of the L2-normalised
# dense descriptors (mean and 5th percentile).

# %%
D_NET = [1, 2, 4, 8, 16, 32, 64]
bounds = {name: node.bound for name, node in neurons.multilevel_nodes(snn.model)}
with torch.no_grad():
    out_ann = ann.model(x_eval)


def with_levels(model, D):
    return neurons.convert(model, {neurons.MSFNode: lambda m: neurons.MSFNode(D=D, x_max=m.x_max)})


def msf_only(D):
    model = neurons.convert(ann.model, {nn.GELU: None, nn.SiLU: None}, D=D)
    for name, node in neurons.multilevel_nodes(model):
        node.set_bound(bounds[name])
    return model


def agreement(out):
    dp = (out["prob"] - out_ann["prob"]).abs()
    cos = torch.nn.functional.cosine_similarity(out["desc"], out_ann["desc"], dim=1)
    return {
        "prob mean abs err": dp.mean().item(),
        "prob max abs err": dp.max().item(),
        "prob rel L1 err": (dp.sum() / out_ann["prob"].abs().sum()).item(),
        "desc cos mean": cos.mean().item(),
        "desc cos p05": cos.flatten().quantile(0.05).item(),
    }


rows = []
with torch.no_grad():
    for D in D_NET:
        out_full = with_levels(snn.model, D)(x_eval)
        if D == 32:  # the swap reproduces the calibrated SNN exactly
            assert torch.equal(out_full["prob"], out_snn32["prob"])
        rows.append({"variant": "full SNN", "D": D, **agreement(out_full)})
        rows.append({"variant": "MSF only", "D": D, **agreement(msf_only(D)(x_eval))})
outputs_vs_D = pd.DataFrame(rows)
print(outputs_vs_D.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
print("mean keypoint probability of the ANN:", f"{out_ann['prob'].mean().item():.4g}")
# What the heads see: the fused FPN feature f [B, 128, H/8, W/8] (a spiking-SiLU output in the SNN)
with torch.no_grad():
    f_snn, f_ann = snn.model.features(x_eval), ann.model.features(x_eval)
f_nonzero = (f_snn != 0).double().mean().item()
f_ann_small = (f_ann.abs() < 0.05).double().mean().item()
print(f"FPN output f: nonzero in SNN {f_nonzero:.4%}; |f| < gamma/2 in ANN {f_ann_small:.2%}")

# %%
fig = Figure(figsize=(12, 4))
ax1, ax2 = fig.subplots(1, 2)
for variant, g in outputs_vs_D.groupby("variant", sort=False):
    ax1.loglog(g["D"], g["prob rel L1 err"], "o-", label=variant)
    ax2.semilogx(g["D"], g["desc cos mean"], "o-", label=f"{variant}, mean")
    ax2.semilogx(g["D"], g["desc cos p05"], "x--", label=f"{variant}, 5th percentile")
for ax in (ax1, ax2):
    ax.set_xscale("log", base=2)
    ax.set_xlabel("D (MSF branches)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
ax1.set_ylabel("sum |p_SNN - p_ANN| / sum p_ANN (dimensionless)")
ax1.set_title("Keypoint probability error vs the ANN")
ax2.set_ylabel("cosine similarity (dimensionless)")
ax2.set_title("Descriptor agreement with the ANN")
fig.tight_layout()
show(fig)
full = outputs_vs_D[outputs_vs_D["variant"] == "full SNN"].set_index("D")
only = outputs_vs_D[outputs_vs_D["variant"] == "MSF only"].set_index("D")
# The smallest D whose full-SNN error is within 10 % of the D = 64 error:
plateau_D = int(full.index[full["prob rel L1 err"] <= 1.1 * full.loc[64, "prob rel L1 err"]][0])
display(
    Markdown(
        f"With only the MSF sites spiking, the probability error falls from "
        f"{only.loc[1, 'prob rel L1 err']:.3g} (D = 1) to {only.loc[64, 'prob rel L1 err']:.3g} "
        f"(D = 64) and the mean descriptor cosine similarity rises from "
        f"{only.loc[1, 'desc cos mean']:.4f} to {only.loc[64, 'desc cos mean']:.4f}. In the full "
        f"SNN the error levels off at {full.loc[64, 'prob rel L1 err']:.3g} (D = 64; "
        f"{full.loc[32, 'prob rel L1 err']:.3g} at D = 32), within 10 % of it from D = "
        f"{plateau_D}: from there on the spiking GELU / SiLU upstream, not D, limit the "
        f"agreement (mean cosine {full.loc[32, 'desc cos mean']:.4f} at D = 32). With these "
        f"random weights that floor is mostly the FPN output: {f_ann_small:.2%} of the ANN's "
        f"fused feature lies within gamma / 2 of 0, so the spiking SiLU at the FPN output leaves "
        f"only {f_nonzero:.4%} of it nonzero and the heads of the full SNN see almost no input; "
        f"the MSF-only variant isolates D's effect from that."
    )
)

# %% [markdown]
# ### Energy against D
#
# More branches mean more levels ($D + 1$) and wider counts: a count up to D needs
# $\lceil \log_2(D+1) \rceil$ bit-planes (`neurons.num_planes`). The layers fed by MSF spikes
# (their input kind in the report is `spike[0..D]`) are billed per convention: `count` bills
# $|k|$ accumulations per fan-out for a count $k$ (grows like D), `bitplane` bills
# popcount$(k)$ accumulations plus the plane-combining additions (grows like $\log_2 D$). The
# profile runs the full SNN of each D on one surface at 80x120 (the counts scale with the pixel
# count; this keeps the notebook fast), linear layers only, fp32 45 nm costs.

# %%
E_RES = (80, 120)
x_energy = torch.from_numpy(rec.surface(rec.reference_times(1)[0], E_RES))[None]
rows = []
for D in D_NET:
    model = with_levels(snn.model, D)
    for convention in ("count", "bitplane"):
        report = energy.profile(model, x_energy, convention=convention, include="linear")
        layers = report.layers
        fed = layers[layers["input_kind"].str.startswith(f"spike[0..{D}]")]
        rows.append(
            {
                "D": D,
                "levels": D + 1,
                "bit-planes": neurons.num_planes(0, D),
                "convention": convention,
                "MSF-fed synops": int(fed["synops"].sum()),
                "MSF-fed shift-adds": int(fed["shift_adds"].sum()),
                "MSF-fed energy (uJ)": fed["energy_pj"].sum() * 1e-6,
                "network linear energy (mJ)": report.energy_mj,
            }
        )
energy_vs_D = pd.DataFrame(rows)
print(energy_vs_D.to_string(index=False, float_format=lambda v: f"{v:.4g}"))

# %%
fig = Figure(figsize=(12, 4))
ax1, ax2 = fig.subplots(1, 2)
for convention, g in energy_vs_D.groupby("convention", sort=False):
    ax1.semilogx(g["D"], g["MSF-fed energy (uJ)"], "o-", label=convention)
ax1.set_xscale("log", base=2)
ax1.set_xlabel("D (MSF branches)")
ax1.set_ylabel("energy of the MSF-fed layers (µJ, fp32 45 nm)")
ax1.set_title(f"Layers fed by MSF spikes, {E_RES[0]}x{E_RES[1]}")
ax1.legend()
ax1.grid(True, which="both", alpha=0.3)
levels = energy_vs_D.drop_duplicates("D")
ax2.semilogx(levels["D"], levels["levels"], "o-", label="levels D + 1")
ax2.semilogx(levels["D"], levels["bit-planes"], "s-", label="bit-planes")
ax2.set_xscale("log", base=2)
ax2.set_yscale("log", base=2)
ax2.set_xlabel("D (MSF branches)")
ax2.set_ylabel("count")
ax2.set_title("Levels and bit-planes of one MSF count")
ax2.legend()
ax2.grid(True, which="both", alpha=0.3)
fig.tight_layout()
show(fig)
e = energy_vs_D.pivot(index="D", columns="convention", values="MSF-fed energy (uJ)")
net = energy_vs_D.pivot(index="D", columns="convention", values="network linear energy (mJ)")
display(
    Markdown(
        f"From D = 1 to D = 64 the MSF-fed layers cost "
        f"{e.loc[64, 'count'] / e.loc[1, 'count']:.1f}x more under `count` but "
        f"{e.loc[64, 'bitplane'] / e.loc[1, 'bitplane']:.1f}x more under "
        f"`bitplane` (D = 32: {e.loc[32, 'count']:.3g} µJ vs {e.loc[32, 'bitplane']:.3g} µJ). "
        f"These layers are a small part of the network (at D = 32, "
        f"{e.loc[32, 'bitplane'] * 1e-3 / net.loc[32, 'bitplane']:.2%} of its linear energy "
        f"under `bitplane`, {e.loc[32, 'count'] * 1e-3 / net.loc[32, 'count']:.2%} under "
        f"`count`): the network's linear energy moves only from {net.loc[1, 'bitplane']:.4f} "
        f"to {net.loc[64, 'bitplane']:.4f} mJ (bitplane) and from {net.loc[1, 'count']:.4f} to "
        f"{net.loc[64, 'count']:.4f} mJ (count) at this size."
    )
)

# %%
print(ran_for())
