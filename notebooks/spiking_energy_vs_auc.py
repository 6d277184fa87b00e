# %% [markdown]
# # Energy against accuracy of the SNN conversions
#
# The paper converts E-S2Feat to an SNN by replacing its activations (`--spiking paper`), which
# leaves every linear operator after a LayerNorm, a residual sum, an attention product or a gating
# product reading dense values: the strict counter bills those as MACs. `--spiking all` puts a
# multi-level neuron (MSF, or signed MSF where values are signed) with D levels in front of each of
# them, so that every linear operator reads spikes. Fine-tuning that SNN through its surrogate
# gradients, with a spike-count regulariser λ·mean|n| (`neurofeat train --finetune snn
# --spike-penalty λ`), trades accuracy for fewer spikes.
#
# Pose AUC takes minutes per network, so it is not recomputed here: this notebook reads what
# `python benchmarks/spiking.py` measured (the command and machine are in `benchmarks/README.md`)
# from `benchmarks/spiking_results.json`, plots it, and recomputes one energy figure live to show
# that the stored numbers are the library's.

# %%
import json
from pathlib import Path

import pandas as pd
import torch
from nbsetup import Figure, ran_for, show  # Agg backend, one torch thread, the notebook's clock

import energy
from neurofeat.input.sample import load_sample
from neurofeat.workflows import load_model

doc = json.loads(Path("../benchmarks/spiking_results.json").read_text())
rows = pd.DataFrame(doc["rows"])
ann = rows.iloc[0]
snn = rows.iloc[1:].copy()
# Conversions are labelled MODE-D; anything else is a fine-tuned checkpoint.
snn["kind"] = [
    m if lab == f"{m}-{d:.0f}" else "fine-tuned"
    for lab, m, d in zip(snn["label"], snn["mode"], snn["D"], strict=True)
]
print(f"ANN: {ann['mj']:.3f} mJ, AUC@5/10/20 {ann['auc@5']:.2f} / {ann['auc@10']:.2f} / "
      f"{ann['auc@20']:.2f}")  # fmt: skip
cols = ["label", "mode", "D", "mj", "ratio", "gsynops", "gmac_linear", "auc@5", "auc@10", "auc@20"]
print(snn[cols].round(3).to_string(index=False))
if "diff@20_lo" in rows:  # paired-bootstrap 95 % intervals (benchmarks/spiking.py --bootstrap)
    n_pairs = int(rows["pairs"].iloc[0])
    print(f"\npaired bootstrap over {n_pairs} held-out pairs: SNN - ANN [points]")
    for _, r in snn.iterrows():
        cells = [
            f"@{t} {r[f'diff@{t}']:+.2f} [{r[f'diff@{t}_lo']:+.2f}, {r[f'diff@{t}_hi']:+.2f}]"
            for t in (5, 10, 20)
        ]
        print(f"  {r['label']:<18}" + "  ".join(cells))

# %% [markdown]
# ## Energy against AUC
#
# Each point is one SNN: energy relative to the ANN's on the same input (strict `operator`
# counting, every category, the shipped sample at 160x240) against AUC@20 on the held-out
# simulated sequences, with its 95 % paired-bootstrap interval where the JSON has one. The
# dashed lines are the targets: SNN/ANN ≤ 0.21 (the paper's 4.8x) and ≤ 0.5, and the ANN's AUC
# minus one point.

# %%
fig = Figure(figsize=(7.5, 4.5))
ax = fig.subplots()
markers = {"paper": "o", "all": "s", "fine-tuned": "^"}
for kind, group in snn.groupby("kind"):
    if "auc@20_lo" in group:  # the 95 % interval of each AUC@20
        err = [group["auc@20"] - group["auc@20_lo"], group["auc@20_hi"] - group["auc@20"]]
        ax.errorbar(group["ratio"], group["auc@20"], yerr=err, fmt=markers.get(kind, "x"),
                    label=kind, capsize=3, lw=0.8)  # fmt: skip
    else:
        ax.scatter(group["ratio"], group["auc@20"], marker=markers.get(kind, "x"), label=kind)
    for _, r in group.iterrows():
        ax.annotate(r["label"], (r["ratio"], r["auc@20"]), fontsize=7, xytext=(3, 3),
                    textcoords="offset points")  # fmt: skip
ax.axhline(ann["auc@20"] - 1.0, ls="--", c="gray", lw=0.8)
ax.axhline(ann["auc@20"], c="k", lw=0.8, label="ANN")
for target in (0.21, 0.5):
    ax.axvline(target, ls="--", c="tab:red", lw=0.8)
ax.set_xlabel("SNN / ANN energy (160x240, operator counting, all categories)")
ax.set_ylabel("AUC@20 [%] (held-out simulated)")
ax.legend(fontsize=8)
show(fig)

# %% [markdown]
# ## The default SNNs on 1993 pairs
#
# The 219 pairs above bound a paired difference to about ±5 points. The converted SNNs were
# measured again on 1993 held-out pairs from 250 simulated sequences
# (`benchmarks/spiking_protocol_1993.json`, command in `benchmarks/README.md`): the paired
# difference to the ANN with its 95 % interval, and for the default SNN its AUC under three
# draws of 1e-6 relative weight noise.


# %%
def against_ann(rows: list[dict]) -> None:
    """Each SNN's paired difference to the ANN (the first row) and, where it was measured, its
    AUC spread under weight noise and the share of spike counts the noise changed."""
    for r in rows[1:]:
        cells = [f"@{t} {r[f'diff@{t}']:+.2f} [{r[f'diff@{t}_lo']:+.2f}, {r[f'diff@{t}_hi']:+.2f}]"
                 for t in (5, 10, 20)]  # fmt: skip
        print(f"{r['label']:<16} SNN/ANN {r['ratio']:.3f}  SNN - ANN: " + "  ".join(cells))
        if "perturbed" in r:
            for t in (5, 10, 20):
                seen = [r[f"auc@{t}"]] + [p[f"auc@{t}"] for p in r["perturbed"]]
                print(
                    f"  weight noise, AUC@{t}: {min(seen):.2f}..{max(seen):.2f} "
                    f"(spread {max(seen) - min(seen):.2f})"
                )
            flipped = [p["flipped"] for p in r["perturbed"]]
            print(f"  spike counts changed by the noise: {min(flipped):.2%}..{max(flipped):.2%}")


big = json.loads(Path("../benchmarks/spiking_protocol_1993.json").read_text())
print(big["protocol"])
against_ann(big["rows"])

# %% [markdown]
# ## RANSAC's chance, averaged out
#
# OpenCV's RANSAC draws its minimal samples from the order of the matches, so any change of
# the matches, one flipped spike count or ulp noise in the weights, re-draws them, and one
# draw moves a pair's error by degrees. The same 1993 pairs with 8 RANSAC draws per pair
# (`neurofeat eval --ransac-draws 8`; `benchmarks/spiking_protocol_1993_ransac8.json`): the
# spread of each network's AUC over the draws alone, and the default SNN's spread under weight
# noise once every AUC is the mean of its 8 draws.

# %%
avg = json.loads(Path("../benchmarks/spiking_protocol_1993_ransac8.json").read_text())
print(avg["protocol"])
for r in avg["rows"]:
    spread = "  ".join(
        f"@{t} {min(r[f'draws@{t}']):.2f}..{max(r[f'draws@{t}']):.2f}" for t in (5, 10, 20)
    )
    print(f"{r['label']:<16} one draw at a time: {spread}")
against_ann(avg["rows"])  # every AUC here the mean of 8 RANSAC draws

# %% [markdown]
# ## Do the synaptic operations follow the events?
#
# On the shared real recordings (240x320 centre crop, the MCTS at the last event), synaptic
# operations per pixel of each conversion against the share of pixels with an event in the last
# 100 ms.

# %%
real = pd.DataFrame(doc["real"])
if len(real):
    variants = [c for c in real.columns if c not in ("file", "event_pixels")]
    print(real.set_index("file").round(3).to_string())
    fig = Figure(figsize=(7.5, 4))
    ax = fig.subplots()
    for v in variants:
        ax.scatter(100 * real["event_pixels"], real[v], label=v)
    ax.set_xlabel("pixels with an event in the last 100 ms [%]")
    ax.set_ylabel("synaptic operations per pixel")
    ax.legend(fontsize=7, ncol=2)
    show(fig)
    for v in variants:
        dense, sparse = (
            real.loc[real["event_pixels"].idxmax(), v],
            real.loc[real["event_pixels"].idxmin(), v],
        )
        print(f"{v}: sparsest / densest scene synops per pixel = {sparse / dense:.3f}")
else:
    print("no real recordings were measured (benchmarks/spiking.py without --realdata)")

# %% [markdown]
# ## Activity gating: a cost that follows the events (issue 29)
#
# `--gated` carries the MCTS's activity mask through the network and zeroes the positions
# without recent events after every norm and bias; the fine-tunes below are SNN-native
# (`neurofeat train --finetune snn`, distilled from the ANN, with the spike-count
# regulariser) on dense and sparse simulated scenes. The alternative to the gate is the
# ungated network fine-tuned with the spike penalty counted only where the gate would be
# closed (`--spike-penalty-at inactive`). What `benchmarks/spiking.py` and
# `benchmarks/keypoints_real.py` measured (`benchmarks/gated_results.json`, commands in
# `benchmarks/README.md`, "Activity gating"): synaptic operations per pixel on each shared
# recording against its share of active pixels, the strict energy against the ANN at 160x240
# on the sample, the paired AUC difference on 1993 pairs x 8 RANSAC draws, and keypoints on
# event-free patches with the detect rule off.

# %%
gated = json.loads(Path("../benchmarks/gated_results.json").read_text())
ft = gated["finetunes"]
print(ft["protocol"])
against_ann(ft["rows"])
for r in ft["energy_only"]:
    print(f"{r['label']:<16} SNN/ANN {r['ratio']:.3f}  (a conversion, not fine-tuned)")
per_file = pd.DataFrame(gated["real_finetunes"]).set_index("file").sort_values("event_pixels")
variants = [c for c in per_file.columns if c != "event_pixels"]
print(per_file.round(3).to_string())
fig = Figure(figsize=(7.5, 4))
ax = fig.subplots()
for v in variants:
    ax.plot(100 * per_file["event_pixels"], per_file[v], marker="o", label=v)
ax.set_xlabel("pixels with an event in the last 100 ms [%]")
ax.set_ylabel("synaptic operations per pixel")
ax.set_ylim(bottom=0)
ax.legend(fontsize=7)
show(fig)
sparsest, densest = per_file.index[0], per_file.index[-1]
for v in variants:
    ratio = per_file.loc[sparsest, v] / per_file.loc[densest, v]
    print(f"{v:<28} sparsest / densest synops per pixel = {ratio:.3f} (target <= 0.5)")
kp = pd.DataFrame(gated["keypoints_event_free"]).pivot(index="file", columns="model",
                                                        values="event_free_pct")  # fmt: skip
print("\nkeypoints on event-free 5x5 patches [%], detect rule off (snn: today's converted SNN)")
print(kp.round(1).to_string())

# %% [markdown]
# ## One figure, recomputed
#
# The energy of the `all` conversion with the stored D, from the shipped weights on the shipped
# sample, as `neurofeat energy --model snn --spiking all --levels D --resolution 160x240` prints
# it. It equals the stored figure when the JSON was written with the shipped weights.

# %%
rec = load_sample()
RES = (160, 240)
x = torch.from_numpy(rec.surface(rec.t_range_us[1], RES))[None]
row = snn[snn["kind"] == "all"].sort_values("D").iloc[0]
model = load_model("snn", recording=rec, resolution=RES, D=int(row["D"]), sites="all").model
mj = energy.profile(model, x).totals["energy_pj"] / 1e9
print(f"all, D={int(row['D'])}: {mj:.4f} mJ now, {row['mj']:.4f} mJ stored")
print(ran_for())
