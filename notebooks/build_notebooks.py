"""Write the neurofeat notebooks from the cell sources below, run them, and save them with outputs.

Usage (from the repository root, in the project's virtual environment)::

    python notebooks/build_notebooks.py                 # all three notebooks
    python notebooks/build_notebooks.py energy_ann_vs_snn  # one of them

Each notebook is built with ``nbformat`` from the cells in :data:`NOTEBOOKS`, executed top to
bottom with ``nbclient`` (kernel ``python3``) and written atomically next to this file, so the
committed ``.ipynb`` files always hold the outputs of a real run. ``tests/test_notebooks.py``
re-executes the committed notebooks and checks that their code cells are exactly the cells below
(edit the cells here, then rebuild; do not edit the ``.ipynb`` files by hand).

Every number in a notebook's prose is computed by a cell: the prose that quotes results is
rendered from code with ``IPython.display.Markdown``; the static Markdown cells quote no results.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

__all__ = ["NOTEBOOKS", "build_notebook", "execute_notebook", "main", "write_notebook"]

HERE = Path(__file__).resolve().parent
KERNEL_NAME = "python3"
CELL_TIMEOUT_S = 600

# Shared first code cell: imports and a PNG renderer that needs no display (Agg canvas).
_SETUP = '''\
import io
import time

import matplotlib

matplotlib.use("Agg")
import pandas as pd
import torch
from IPython.display import Image, Markdown, display
from matplotlib.figure import Figure

# One intra-op thread: on a small shared CPU, thread hand-offs cost more than they save here
# (several times slower with 2 threads on a loaded 2-core machine); remove it on a big machine.
torch.set_num_threads(1)
pd.set_option("display.width", 140)
pd.set_option("display.max_columns", 20)
NOTEBOOK_START = time.perf_counter()


def show(fig: Figure) -> None:
    """Render ``fig`` as a PNG output cell (Agg canvas; no display server needed)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80, bbox_inches="tight")
    display(Image(buf.getvalue()))\
'''

_FOOTER = """\
print(f"notebook ran in {time.perf_counter() - NOTEBOOK_START:.1f} s")\
"""


def _cells(*items: tuple[str, str]) -> list[tuple[str, str]]:
    return list(items)


def md(text: str) -> tuple[str, str]:
    return ("markdown", text.strip("\n"))


def code(text: str) -> tuple[str, str]:
    return ("code", text.strip("\n"))


# ---------------------------------------------------------------------------------------------
# 1. Quantisation error of the MSF neuron against D
# ---------------------------------------------------------------------------------------------
QUANTISATION = _cells(
    md(r"""
# MSF quantisation error against the number of branches D

The MSF neuron (paper Sec. III-B-1) replaces ReLU by an integer spike count
$n_D(x) = \mathrm{clip}(\lfloor x/\Delta + 1/2 \rfloor, 0, D)$ (Eq. 1) with step
$\Delta = x_{max}/D$, and outputs $\hat x_D = \Delta\, n_D(x)$ (Eq. 2). Eq. (3) bounds its error
by $|\hat x_D - x| \le \Delta/2 = x_{max}/(2D)$ on $[0, x_{max}]$. This notebook measures

1. the maximum and RMS error against D (1 to 64) for uniform inputs, with the bound drawn over it;
2. the saturation error beyond $x_{max}$, which the bound does not cover;
3. the same errors for the activations recorded at the network's ReLU (MSF) sites on the shipped
   sample recording;
4. the effect of D on the network's outputs (keypoint probability and descriptors, SNN against
   the ANN it was converted from) and on energy (levels and bit-planes grow with D).

Everything is computed with the library: `neurons.functional.msf_reconstruct` (Eq. 1-2),
`neurofeat.workflows.prepare_model` (conversion and calibration), `neurons.convert`,
`energy.profile`. The networks carry **seeded random weights** (`weights="random"`: the library's
default is now the trained ANN that ships with neurofeat; this notebook keeps the random network
its analysis was written for), so section 4 measures how faithfully the SNN reproduces *this*
ANN, not detection quality.
"""),
    code(_SETUP),
    code("""
from torch import nn

import energy
import neurons
from neurofeat.input.sample import load_sample
from neurofeat.workflows import prepare_model
from neurons.functional import msf_reconstruct
"""),
    md(r"""
## 1. Uniform inputs

One million inputs drawn uniformly from $[0, x_{max}]$ with $x_{max} = 1$ (errors are then in
units of $x_{max}$), quantised by Eq. (1)-(2) for every D from 1 to 64. The last two columns
compare the measured maximum with the bound of Eq. (3) and the measured RMS with
$\Delta/\sqrt{12}$, the RMS error of a uniform quantiser on uniformly spread inputs.
"""),
    code("""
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
"""),
    code("""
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
"""),
    md(r"""
## 2. Saturation beyond $x_{max}$

Eq. (3) holds only on $[0, x_{max}]$: above it the count is clipped at D, so the output stays at
$x_{max}$ and the error grows as $x - x_{max}$ whatever D is. Inputs below 0 give count 0, which
is exactly ReLU's output, so they cost nothing.
"""),
    code("""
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
"""),
    md(r"""
## 3. Activations recorded at the network's ReLU sites

The E-S2Feat SNN (`prepare_model("snn", weights="random")`: the seed-0 ANN converted with D = 32 and calibrated by
the maximum over 4 MCTS surfaces of the sample recording at 160x240) has MSF neurons at the
ReLU sites of the detector, descriptor and semantic heads. Each site's $x_{max}$ is the largest
ANN activation seen during calibration.

**How the distributions are recorded:** a forward hook on every `neurons.MSFNode` of the
calibrated SNN keeps the tensor that enters the neuron (the membrane input, i.e. the value the
ANN's ReLU would receive) while the SNN runs on a *held-out* surface of the same recording (a
reference time between two calibration times), so inputs above the calibrated $x_{max}$ are
possible.
"""),
    code("""
RESOLUTION = (160, 240)  # height x width; the MSF bounds are per site, independent of size
rec = load_sample()
snn = prepare_model("snn", recording=rec, resolution=RESOLUTION, weights="random")  # D=32, gamma=0.1
ann = prepare_model("ann", weights="random")  # the same seed: the ANN the SNN came from
calibration_times = rec.reference_times(4)  # the surfaces prepare_model calibrated on
t_held_out = rec.reference_times(3)[1]  # half-way between two calibration times
assert t_held_out not in calibration_times
x_eval = torch.from_numpy(rec.surface(t_held_out, RESOLUTION))[None]
print("weights:    ", snn.weights)
print("calibration:", snn.calibration)
print("calibration times (us):", calibration_times)
print("held-out time (us):    ", t_held_out, "-> input", tuple(x_eval.shape))
"""),
    code("""
def record_msf_inputs(model, x):
    \"\"\"Run ``model`` on ``x``; return {site: flattened MSF input}, {site: x_max}, outputs.\"\"\"
    sites = [(n, m) for n, m in neurons.multilevel_nodes(model) if isinstance(m, neurons.MSFNode)]
    inputs = {}

    def keep_input(name):
        def hook(module, args, output):
            inputs[name] = args[0].detach().flatten().double()

        return hook

    handles = [node.register_forward_hook(keep_input(name)) for name, node in sites]
    try:
        with torch.no_grad():
            out = model(x)
    finally:
        for handle in handles:
            handle.remove()
    return inputs, {name: node.x_max for name, node in sites}, out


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
"""),
    code("""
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
"""),
    md(r"""
### Error against D on the recorded inputs

For every site and every D from 1 to 64 the recorded inputs are quantised with the site's
$x_{max}$ (step $x_{max}/D$) and compared with ReLU, over the inputs ReLU passes ($x > 0$),
in units of the site's $x_{max}$ (so the bound of Eq. 3 is $1/(2D)$ at every site).
"""),
    code("""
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
"""),
    code("""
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
"""),
    md(r"""
## 4. Effect of D on the network's outputs and energy

The calibrated bounds do not depend on D (calibration runs every site as its ANN activation), so
an SNN with another D is obtained exactly by swapping each MSF neuron for one with the same
$x_{max}$ and a different D: `neurons.convert(snn, {neurons.MSFNode: lambda m:
neurons.MSFNode(D=D, x_max=m.x_max)})`. Two variants are compared with the ANN on the held-out
surface:

* **full SNN**: spiking GELU and SiLU (gamma = 0.1) stay in place, only D changes;
* **MSF only**: the ANN with only its ReLUs converted (`neurons.convert(ann, {nn.GELU: None,
  nn.SiLU: None}, D=D)`, bounds copied from the calibrated SNN), which isolates the error that D
  controls from the floor that the spiking GELU / SiLU set.

Keypoint probability: mean and maximum absolute difference of the full-resolution probability
map, and the relative L1 error. Descriptors: cosine similarity per pixel of the L2-normalised
dense descriptors (mean and 5th percentile).
"""),
    code("""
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
"""),
    code("""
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
"""),
    md(r"""
### Energy against D

More branches mean more levels ($D + 1$) and wider counts: a count up to D needs
$\lceil \log_2(D+1) \rceil$ bit-planes (`neurons.num_planes`). The layers fed by MSF spikes
(their input kind in the report is `spike[0..D]`) are billed per convention: `count` bills
$|k|$ accumulations per fan-out for a count $k$ (grows like D), `bitplane` bills
popcount$(k)$ accumulations plus the plane-combining additions (grows like $\log_2 D$). The
profile runs the full SNN of each D on one surface at 80x120 (the counts scale with the pixel
count; this keeps the notebook fast), linear layers only, fp32 45 nm costs.
"""),
    code("""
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
"""),
    code("""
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
"""),
    code(_FOOTER),
)


# ---------------------------------------------------------------------------------------------
# 2. Spiking GELU and the tail-corrected spiking SiLU
# ---------------------------------------------------------------------------------------------
SPIKING = _cells(
    md(r"""
# Spiking GELU and the tail-corrected spiking SiLU

E-S2Feat replaces GELU (attention MLPs) and SiLU (FPN) by signed multi-level neurons (paper
Sec. III-B). Each is a continuous approximation $Z$ quantised with step $\gamma$ into signed
integer counts in $[-m, M]$:

* spiking GELU: $Z_{wide}(x) = w_0 x + c\sqrt{x^2+\delta} + b_0 + \sum_j \kappa_j H(x/\sigma_j)$
  (Eq. 4), counts $\mathrm{clip}(R(Z_{wide}/\gamma), -m_G, M_G)$ (Eq. 6-7);
* spiking SiLU, tail-corrected wavelet (TCW): $\mathrm{SiLU}(x) = \mathrm{ReLU}(x) + r(|x|)$
  (Eq. 8), only the bounded residual is fitted, $\hat r(u) = \sum_j \kappa_j H((u-\mu_j)/\sigma_j)$
  (Eq. 9), $Z_{TCW} = \mathrm{ReLU}(x) + \hat r(|x|)$ (Eq. 10), counts
  $\mathrm{clip}(\lfloor Z_{TCW}/\gamma + 1/2\rfloor, -m_S, M_S)$ (Eq. 12-13);

with the Mexican hat $H(u) = (1-u^2)e^{-u^2/2}$. This notebook measures, with the shipped
fitted constants (`neurons.load_gelu_params`, `neurons.load_silu_params`): the continuous
approximation error, the quantised error against $\gamma$, the spike ranges $m$ / $M$ (also at
the sites of the calibrated network), and the tail argument of the paper: a finite wavelet
expansion *without* the tail correction against TCW on $[-16, 16]$ and beyond.
"""),
    code(_SETUP),
    code("""
import numpy as np
import torch.nn.functional as F
from scipy.optimize import least_squares

import neurons
from neurofeat.input.sample import load_sample
from neurofeat.workflows import prepare_model, spiking_sites
from neurons.functional import EPS_GELU, EPS_SILU, negative_count_range, positive_count_range

gelu_params = neurons.load_gelu_params()
silu_params = neurons.load_silu_params()
print("GELU (Eq. 4):", gelu_params)
print("SiLU TCW (Eq. 9):", silu_params)
print(f"eps_G = -min GELU = {EPS_GELU:.6f}, eps_S = -min SiLU = {EPS_SILU:.6f}")
"""),
    md(r"""
## 1. Continuous approximation error

$Z_{wide}$ against GELU (erf form) and $Z_{TCW}$ against SiLU, evaluated in float64 with
`neurons.z_wide` / `neurons.z_tcw` on $[-16, 16]$ (the paper's fitting range) and on wider
intervals.
"""),
    code("""
rows = []
for half_width in (16.0, 48.0, 1000.0):
    x = torch.linspace(-half_width, half_width, 200_001, dtype=torch.float64)
    err_g = (neurons.z_wide(x, gelu_params) - F.gelu(x)).abs()
    err_s = (neurons.z_tcw(x, silu_params) - F.silu(x)).abs()
    rows.append(
        {
            "interval": f"[-{half_width:g}, {half_width:g}]",
            "max |Z_wide - GELU|": err_g.max().item(),
            "max |Z_TCW - SiLU|": err_s.max().item(),
        }
    )
continuous = pd.DataFrame(rows)
print(continuous.to_string(index=False, float_format=lambda v: f"{v:.3e}"))

x = torch.linspace(-16, 16, 32_001, dtype=torch.float64)
fig = Figure(figsize=(12, 4))
ax1, ax2 = fig.subplots(1, 2)
ax1.plot(x, neurons.z_wide(x, gelu_params) - F.gelu(x), label="Z_wide - GELU")
ax1.plot(x, neurons.z_tcw(x, silu_params) - F.silu(x), label="Z_TCW - SiLU")
ax1.set_xlabel("input x")
ax1.set_ylabel("approximation error (same units as the activation)")
ax1.set_title("Continuous approximation error on [-16, 16]")
ax1.legend()
ax1.grid(alpha=0.3)
xs = torch.linspace(-5, 5, 2001, dtype=torch.float64)
ax2.plot(xs, F.gelu(xs), "k-", lw=3, alpha=0.3, label="GELU")
ax2.plot(xs, neurons.z_wide(xs, gelu_params), "C0--", label="Z_wide")
ax2.plot(xs, F.silu(xs), "k:", lw=3, alpha=0.3, label="SiLU")
ax2.plot(xs, neurons.z_tcw(xs, silu_params), "C1--", label="Z_TCW")
ax2.set_xlabel("input x")
ax2.set_ylabel("activation")
ax2.set_title("The approximations next to the exact functions")
ax2.legend()
ax2.grid(alpha=0.3)
fig.tight_layout()
show(fig)
c16 = continuous.iloc[0]
display(
    Markdown(
        f"On [-16, 16] the continuous errors are {c16['max |Z_wide - GELU|']:.2e} (GELU) and "
        f"{c16['max |Z_TCW - SiLU|']:.2e} (SiLU), far below half a quantisation step at the "
        f"paper's gamma = 0.1 ({0.1 / 2:g}); TCW stays at "
        f"{continuous.iloc[-1]['max |Z_TCW - SiLU|']:.2e} even on [-1000, 1000]."
    )
)
"""),
    md(r"""
## 2. Quantised error against $\gamma$

The neurons themselves (`neurons.SpikingGELU(gamma, y_max)`, `neurons.SpikingSiLU(gamma,
x_max)`) with a bound of 4 are run on a fine grid of $[-8, 4]$ (inside the positive bound, so
only the rounding and the negative clip matter). Rounding to the nearest level costs at most
$\gamma/2$; the measured maximum can exceed it only by the continuous error of section 1.
"""),
    code("""
BOUND = 4.0
GAMMAS = [0.025, 0.05, 0.1, 0.2, 0.4]
x_grid = torch.linspace(-8.0, BOUND, 240_001, dtype=torch.float64)
rows = []
staircase = {}
for gamma in GAMMAS:
    for kind, neuron, exact in (
        ("GELU", neurons.SpikingGELU(gamma=gamma, y_max=BOUND), F.gelu),
        ("SiLU", neurons.SpikingSiLU(gamma=gamma, x_max=BOUND), F.silu),
    ):
        with torch.no_grad():
            y = neuron(x_grid)
        err = (y - exact(x_grid)).abs()
        rows.append(
            {
                "neuron": kind,
                "gamma": gamma,
                "counts": f"[{neuron.count_min}, {neuron.count_max}]",
                "max |err|": err.max().item(),
                "gamma/2": gamma / 2,
                "max / (gamma/2)": err.max().item() / (gamma / 2),
                "rms err": err.square().mean().sqrt().item(),
                "rms / (gamma/sqrt 12)": err.square().mean().sqrt().item() / (gamma / 12**0.5),
            }
        )
        if gamma == 0.1:
            staircase[kind] = y
quantised = pd.DataFrame(rows)
# Rounding costs at most gamma/2; the rest is the continuous error of section 1 (on [-16, 16]):
excess = quantised["max |err|"] - quantised["gamma/2"]
continuous_max = continuous.set_index("interval").loc["[-16, 16]"]
limit = quantised["neuron"].map(
    {"GELU": continuous_max["max |Z_wide - GELU|"], "SiLU": continuous_max["max |Z_TCW - SiLU|"]}
)
quantised["excess over gamma/2"] = excess
assert (excess <= limit * (1 + 1e-6)).all()
print(quantised.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
"""),
    code("""
fig = Figure(figsize=(12, 4))
ax1, ax2 = fig.subplots(1, 2)
for kind, g in quantised.groupby("neuron", sort=False):
    ax1.loglog(g["gamma"], g["max |err|"], "o-", label=f"spiking {kind}, max")
    ax1.loglog(g["gamma"], g["rms err"], "s--", label=f"spiking {kind}, RMS")
ax1.loglog(GAMMAS, [g / 2 for g in GAMMAS], "k-", label="gamma / 2")
ax1.set_xticks(GAMMAS, [f"{g:g}" for g in GAMMAS])
ax1.minorticks_off()
ax1.set_xlabel("gamma (output step)")
ax1.set_ylabel("|output - exact activation| on [-8, 4]")
ax1.set_title("Quantised error against gamma")
ax1.legend(fontsize=8)
ax1.grid(True, which="both", alpha=0.3)
near = (x_grid > -4) & (x_grid < 2)
ax2.plot(x_grid[near], F.gelu(x_grid[near]), "k-", alpha=0.4, label="GELU")
ax2.step(x_grid[near], staircase["GELU"][near], where="post", label="spiking GELU, gamma 0.1")
ax2.plot(x_grid[near], F.silu(x_grid[near]), "k:", alpha=0.6, label="SiLU")
ax2.step(x_grid[near], staircase["SiLU"][near], where="post", label="spiking SiLU, gamma 0.1")
ax2.set_xlabel("input x")
ax2.set_ylabel("output (gamma x count)")
ax2.set_title("Signed spike outputs at gamma = 0.1")
ax2.legend(fontsize=8)
ax2.grid(alpha=0.3)
fig.tight_layout()
show(fig)
q = quantised.set_index(["neuron", "gamma"])
display(
    Markdown(
        f"The maximum error is {quantised['max / (gamma/2)'].min():.3f} to "
        f"{quantised['max / (gamma/2)'].max():.3f} times gamma/2 over all gammas tried, the "
        f"excess (at most {quantised['excess over gamma/2'].max():.2e}) never larger than the "
        f"continuous error of section 1; at "
        f"gamma = 0.1 it is {q.loc[('GELU', 0.1), 'max |err|']:.4f} (GELU) and "
        f"{q.loc[('SiLU', 0.1), 'max |err|']:.4f} (SiLU). Halving gamma halves the error and "
        f"doubles the number of levels."
    )
)
"""),
    md(r"""
## 3. Spike ranges $m$ and $M$

$m = \max(1, \lceil \varepsilon/\gamma \rceil)$ covers the negative dip of the activation
(Eq. 7, 13); $M = \lceil \mathrm{bound}/\gamma \rceil$ comes from the calibrated positive bound.
The lowest output, $-m\gamma$, must reach $-\varepsilon$ so that negative clipping never bites.
"""),
    code("""
rows = []
for gamma in GAMMAS:
    m_g = negative_count_range(EPS_GELU, gamma)
    m_s = negative_count_range(EPS_SILU, gamma)
    rows.append(
        {
            "gamma": gamma,
            "m_G": m_g,
            "-m_G*gamma": -m_g * gamma,
            "m_S": m_s,
            "-m_S*gamma": -m_s * gamma,
            "M for bound 4": positive_count_range(BOUND, gamma),
            "GELU dip covered": -m_g * gamma <= -EPS_GELU,
            "SiLU dip covered": -m_s * gamma <= -EPS_SILU,
        }
    )
ranges = pd.DataFrame(rows)
print(ranges.to_string(index=False))
r01 = ranges.set_index("gamma").loc[0.1]
display(
    Markdown(
        f"At the paper's gamma = 0.1: m_G = {r01['m_G']} (lowest output {r01['-m_G*gamma']:g} "
        f"<= -{EPS_GELU:.4f}) and m_S = {r01['m_S']} (lowest output {r01['-m_S*gamma']:g} <= "
        f"-{EPS_SILU:.4f}). Using GELU's m_G = {r01['m_G']} for SiLU would clip its dip at "
        f"{-r01['m_G'] * 0.1:g}, an error of {EPS_SILU - r01['m_G'] * 0.1:.4f}: this is why the "
        f"paper derives m_S from eps_S."
    )
)
"""),
    md(r"""
### At the sites of the calibrated network

`prepare_model("snn", weights="random")` converts the seed-0 E-S2Feat ANN (seeded random
weights; the library's default is now the shipped trained ANN) and calibrates each site's bound on 4 MCTS surfaces of the sample recording at
160x240. The table lists each site's count range; one forward pass on another surface then
shows how often the counts sit at the ends of their range (read from each neuron's
`last_counts`).
"""),
    code("""
rec = load_sample()
snn = prepare_model("snn", recording=rec, resolution=(160, 240), weights="random")
print(snn.calibration)
table = spiking_sites(snn.model)
signed = table[table["type"].isin(["SpikingGELU", "SpikingSiLU"])]
print(
    signed.groupby("type")
    .agg(
        sites=("name", "size"),
        count_min=("count_min", "min"),
        count_max_lo=("count_max", "min"),
        count_max_hi=("count_max", "max"),
        bound_lo=("bound_value", "min"),
        bound_hi=("bound_value", "max"),
    )
    .to_string()
)
t_other = rec.reference_times(3)[1]  # 150 ms: between the calibration surfaces
x_other = torch.from_numpy(rec.surface(t_other, (160, 240)))[None]
with torch.no_grad():
    snn.model(x_other)
rows = []
for name, node in neurons.multilevel_nodes(snn.model):
    if isinstance(node, (neurons.SpikingGELU, neurons.SpikingSiLU)):
        c = node.last_counts
        rows.append(
            {
                "type": type(node).__name__,
                "site": name,
                "at -m": (c == node.count_min).double().mean().item(),
                "negative": (c < 0).double().mean().item(),
                "at M": (c == node.count_max).double().mean().item(),
            }
        )
ends = pd.DataFrame(rows)
print(ends.groupby("type")[["at -m", "negative", "at M"]].agg(["mean", "max"]).to_string())
"""),
    code("""
g = ends.groupby("type")
display(
    Markdown(
        f"All {len(signed)} signed sites share m = {-signed['count_min'].max()} or "
        f"{-signed['count_min'].min()} by type (GELU / SiLU) while M follows each site's bound "
        f"(GELU {int(signed[signed['type'] == 'SpikingGELU']['count_max'].min())} to "
        f"{int(signed[signed['type'] == 'SpikingGELU']['count_max'].max())}, SiLU "
        f"{int(signed[signed['type'] == 'SpikingSiLU']['count_max'].min())} to "
        f"{int(signed[signed['type'] == 'SpikingSiLU']['count_max'].max())}). Counts at the "
        f"lowest level -m are not clipping: the exact activations never go below -m*gamma, and "
        f"the inputs near their minimum round to -m (on average "
        f"{g['at -m'].mean()['SpikingGELU']:.2%} of the GELU outputs and "
        f"{g['at -m'].mean()['SpikingSiLU']:.2%} of the SiLU outputs). At most "
        f"{g['at M'].max().max():.3%} of the outputs of any site reach M on this surface, "
        f"which was not among the calibration surfaces."
    )
)
"""),
    md(r"""
## 4. The tail: a finite wavelet expansion without tail correction against TCW

The paper argues (Sec. III-B, spiking SiLU) that an approximation made of a linear term, a
constant and finitely many wavelets cannot follow SiLU's two asymptotes (slope 1 at $+\infty$,
slope 0 at $-\infty$): the wavelets decay, so far from 0 only the linear term is left, and
more bases cannot remove that tail error. We fit such an expansion directly to SiLU on $[-16, 16]$,

$$Z_{naive}(x) = w\,x + b + \sum_{j=1}^{B} \kappa_j H\!\left(\frac{x-\mu_j}{\sigma_j}\right),$$

with free $w, b, \kappa_j, \mu_j, \sigma_j$ (least squares on a 0.05 grid,
`scipy.optimize.least_squares`, at most 200 evaluations to keep the notebook fast), for $B = 3$
(the TCW budget) and $B = 8$. The wavelet sum is evaluated with the library's
`neurons.functional.tcw_residual` (the same Mexican-hat sum as Eq. 9, here applied to signed
$x$). TCW is the shipped spiking-SiLU fit.
"""),
    code("""
x_fit = torch.linspace(-16.0, 16.0, 641, dtype=torch.float64)  # step 0.05
silu_fit = F.silu(x_fit)


def unpack(p, B):
    w, b = p[0], p[1]
    params = neurons.SiluWaveletParams(
        kappa=tuple(p[2 : 2 + B]),
        mu=tuple(p[2 + B : 2 + 2 * B]),
        sigma=tuple(np.exp(p[2 + 2 * B :])),
    )
    return w, b, params


def z_naive(x, p, B):
    w, b, params = unpack(p, B)
    return w * x + b + neurons.functional.tcw_residual(x, params)


def fit_naive(B):
    # Start: slope 1/2 (the average of SiLU's two asymptotic slopes), hats spread over the range.
    p0 = np.concatenate(
        [[0.5, 0.0], np.full(B, 0.5), np.linspace(-12, 12, B), np.log(np.full(B, 4.0))]
    )
    res = least_squares(
        lambda p: (z_naive(x_fit, p, B) - silu_fit).numpy(), p0, max_nfev=200, x_scale="jac"
    )
    print(f"B = {B}: {res.nfev} evaluations, {res.message}")
    return res.x


naive = {B: fit_naive(B) for B in (3, 8)}
x_far = torch.linspace(-80.0, 80.0, 16001, dtype=torch.float64)
inside = x_far.abs() <= 16
x_tail = torch.tensor([-1000.0, -500.0, 500.0, 1000.0], dtype=torch.float64)


def approximations(x):
    z = {f"no tail correction, B={B}": z_naive(x, p, B) for B, p in naive.items()}
    z["TCW (shipped), B=3"] = neurons.z_tcw(x, silu_params)
    return z


def reach(params):
    # Where the hats have decayed: max_j |mu_j| + 3 sigma_j (|H| < 0.09 beyond 3 sigma).
    return max(abs(m) + 3 * sg for m, sg in zip(params.mu, params.sigma, strict=True))


curves = approximations(x_far)
rows = []
for (label, z), z_tail in zip(curves.items(), approximations(x_tail).values(), strict=True):
    err = (z - F.silu(x_far)).abs()
    e_tail = (z_tail - F.silu(x_tail)).abs()
    B = int(label.split("B=")[1])
    naive_fit = label.startswith("no tail")
    rows.append(
        {
            "approximation": label,
            "slope w": unpack(naive[B], B)[0] if naive_fit else None,
            "hats reach |x|": reach(unpack(naive[B], B)[2] if naive_fit else silu_params),
            "max err on [-16,16]": err[inside].max().item(),
            "share of [-16,16] with err > gamma/2": (err[inside] > 0.05).double().mean().item(),
            "max err on [-80,80]": err.max().item(),
            "err at x=-1000": e_tail[0].item(),
            "err at x=+1000": e_tail[3].item(),
            # growth of the error per unit |x| far out, where every wavelet has decayed
            "d err/d|x|, x<0": ((e_tail[0] - e_tail[1]) / 500).item(),
            "d err/d|x|, x>0": ((e_tail[3] - e_tail[2]) / 500).item(),
        }
    )
tails = pd.DataFrame(rows)
print(tails.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
"""),
    code("""
fig = Figure(figsize=(12, 4))
ax1, ax2 = fig.subplots(1, 2)
for label, z in curves.items():
    ax1.semilogy(x_far, (z - F.silu(x_far)).abs().clamp_min(1e-8), label=label)
ax1.set_ylim(5e-9, None)
ax1.axvspan(-16, 16, color="k", alpha=0.07, label="fitting range [-16, 16]")
ax1.axhline(0.05, color="k", ls="--", lw=1, label="gamma / 2 = 0.05")
ax1.set_xlabel("input x")
ax1.set_ylabel("|Z - SiLU| (log scale, floored at 1e-8)")
ax1.set_title("Approximation error inside and outside the fitting range")
ax1.legend(fontsize=7)
ax1.grid(True, which="both", alpha=0.3)
for label, z in curves.items():
    ax2.plot(x_far, z, label=label)
ax2.plot(x_far, F.silu(x_far), "k:", lw=2, label="SiLU")
ax2.set_xlabel("input x")
ax2.set_ylabel("activation")
ax2.set_title("Asymptotes: the linear term alone is left far from 0")
ax2.legend(fontsize=7)
ax2.grid(alpha=0.3)
fig.tight_layout()
show(fig)
t = tails.set_index("approximation")
n3, n8, tcw = (
    t.loc["no tail correction, B=3"],
    t.loc["no tail correction, B=8"],
    t.loc["TCW (shipped), B=3"],
)
display(
    Markdown(
        f"Without the tail correction the fit has to pick one slope for both tails (w = "
        f"{n3['slope w']:.3f} for B = 3, {n8['slope w']:.3f} for B = 8). On [-16, 16] its "
        f"maximum error is {n3['max err on [-16,16]']:.3g} (B = 3) and "
        f"{n8['max err on [-16,16]']:.3g} (B = 8), above half a step on "
        f"{n3['share of [-16,16] with err > gamma/2']:.1%} and "
        f"{n8['share of [-16,16] with err > gamma/2']:.1%} of the interval. Outside it the "
        f"error grows without bound (up to {n3['max err on [-80,80]']:.3g} and "
        f"{n8['max err on [-80,80]']:.3g} on [-80, 80]; at x = -1000: "
        f"{n3['err at x=-1000']:.4g} and {n8['err at x=-1000']:.4g}), by "
        f"{n3['d err/d|x|, x<0']:.4f} and {n8['d err/d|x|, x<0']:.4f} per unit of |x| for "
        f"x < 0 and {n3['d err/d|x|, x>0']:.4f} and {n8['d err/d|x|, x>0']:.4f} for x > 0: the "
        f"mismatch between w and the asymptotic slopes 0 and 1, whatever B. More bases shrink "
        f"the error inside the fitting range only (the hats of the B = 8 fit reach out to "
        f"|x| = {n8['hats reach |x|']:.0f} before they decay). TCW with the same B = 3 has a "
        f"maximum error of "
        f"{tcw['max err on [-16,16]']:.2e} on [-16, 16], {tcw['max err on [-80,80]']:.2e} on "
        f"[-80, 80] and {tcw['err at x=-1000']:.1e} / {tcw['err at x=+1000']:.1e} at x = "
        f"-1000 / +1000: ReLU carries "
        f"both asymptotes exactly, and the wavelets only fit the residual that decays to 0."
    )
)
"""),
    code(_FOOTER),
)


# ---------------------------------------------------------------------------------------------
# 3. Energy: SuperEvent, E-S2Feat ANN and SNN
# ---------------------------------------------------------------------------------------------
ENERGY = _cells(
    md(r"""
# Energy of SuperEvent, the E-S2Feat ANN and its SNN

`energy.profile` runs one forward pass under an operator-level counter and bills every count
with a CMOS cost table (Horowitz, ISSCC 2014, 45 nm; the unit costs are printed with every
report below). It reports
MACs (dense inputs), synaptic operations (spike inputs, known by their origin at a spiking
neuron), neuron updates, normalisation, softmax and elementwise operations per layer. This
notebook shows

1. per-layer energy of `superevent`, `ann` and `snn`;
2. the two spike conventions (`count`: a spike of count k costs |k| ACs; `bitplane`: popcount(|k|)
   ACs plus shift-adds) and the cost presets;
3. how energy scales with resolution;
4. the paper's table beside ours, with linear-only energy (`include="linear"`, the usual
   $E = E_{MAC}\cdot\mathrm{MACs} + E_{AC}\cdot\mathrm{SOPs}$ recipe) and all-category energy,
   and the operation counts behind every mJ figure.

The networks carry **seeded random weights** (seed 0, `weights="random"`; the library's default
is now the trained ANN that ships with neurofeat, whose figures `benchmarks/README.md` lists).
Operation
counts of the ANNs do not depend on the weights; the SNN's synaptic operations do (they follow
its spike counts), so its figures are those of this calibrated random network on the sample
recording.
"""),
    code(_SETUP),
    code("""
import numpy as np

import energy
from neurofeat.input.sample import load_sample
from neurofeat.workflows import prepare_model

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
    "superevent": prepare_model("superevent", weights="random"),
    "ann": prepare_model("ann", weights="random"),
    "snn": prepare_model("snn", recording=rec, resolution=RES, weights="random"),
}
for name, prepared in models.items():
    print(f"{name:10s} {prepared.params:>9,} parameters; {prepared.weights}")
print("snn calibration:", models["snn"].calibration)
print("input:", tuple(x.shape), f"MCTS at t_ref = {t_ref} us")
"""),
    md(r"""
## 1. Per-layer energy at 160x240

One profile per network with all compute categories billed (`include=None`), fp32 45 nm, the
`bitplane` convention (the library default). `EnergyReport.recost` re-bills the same counts with
other categories or presets without running the network again.
"""),
    code("""
reports = {name: energy.profile(p.model, x) for name, p in models.items()}
for report in reports.values():
    print(report.summary(), end="\\n\\n")
"""),
    code("""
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
"""),
    code("""
comparison = energy.compare(reports["ann"], reports["snn"], labels=("ANN", "SNN"))
show(energy.plot_energy(comparison, top=25))
show(energy.plot_energy(reports["superevent"], top=12))
"""),
    code("""
snn_layers = reports["snn"].layers
snn_linear = snn_layers[snn_layers["category"] == "linear"]
mac_pj = snn_linear["macs"].sum() * reports["snn"].costs.e_mac_pj
dense_share = mac_pj / snn_linear["energy_pj"].sum()
kind = snn_linear["input_kind"].str.split("[").str[0]
kind = kind.where(~snn_linear["input_kind"].str.contains(r"\\+dense"), "mixed")
kinds = snn_linear.assign(kind=kind)
print("SNN linear ops by input kind (spike = fed by a spiking neuron; mixed = spikes")
print("concatenated with dense values, whose dense channels are MACs):")
print(kinds.groupby("kind")[["macs", "synops", "shift_adds", "energy_pj"]].sum().to_string())
print("\\nthe SNN's most expensive linear ops and what feeds them:")
top_ops = snn_linear.sort_values("energy_pj", ascending=False).head(8)
print(top_ops[["name", "op", "input_kind", "macs", "synops", "energy_pj"]].to_string(index=False))
fire = reports["snn"].firing
fpn_out = fire[fire["name"].str.startswith("fpn.")].iloc[-1]  # the last FPN site = its output
sem = parts.loc["ann", ["semantic_head", "semantic_attention", "semantic_fusion"]].sum()
print(
    f"\\nFPN output site {fpn_out['name']}: counts [{fpn_out['count_min']}, "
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
        f"The semantic branch alone costs {sem:.3f} mJ in the ANN. The heads are cheap in the SNN "
        f"because the FPN output site `{fpn_out['name']}` fired on only "
        f"{fpn_out['fired_fraction']:.3%} of its elements: with random weights the late FPN "
        f"activations are mostly below gamma / 2, so the synaptic operations of these layers "
        f"say little about a trained network."
    )
)
"""),
    md(r"""
## 2. Conventions and cost presets

The SNN is profiled a second time with `convention="count"`. The ANNs have no spike inputs, so
both conventions give them the same counts (checked below for the E-S2Feat ANN). Then every
report is re-billed with each Horowitz preset, linear-only and all categories.
"""),
    code("""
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
print("\\nSNN / ANN, linear only:")
print(
    (lin.loc[["snn (bitplane)", "snn (count)"]] / lin.loc["ann"]).to_string(
        float_format=lambda v: f"{v:.3f}"
    )
)
counts = pd.DataFrame({label: linear_counts(r) for label, r in runs.items()}).T
print("\\ncounts behind the linear-only figures:")
print(counts.to_string())
"""),
    code("""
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
"""),
    md(r"""
## 3. Scaling with resolution

The three networks at 80x120, 160x240 and 480x640 (centre crops of the same sample surface;
the SNN keeps the bounds calibrated at 160x240, bitplane convention), linear only, fp32 45 nm.
Every layer is convolutional or windowed (5x5 partitions), so SuperEvent's MACs grow exactly
with the pixel count, and the E-S2Feat ANN's almost (the fully connected layers of its SE channel
attention run once per image); the SNN's synaptic operations follow the events in the crop.
"""),
    code("""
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
"""),
    code("""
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
"""),
    md(r"""
## 4. The paper's table beside ours

The paper reports SuperEvent 7.50 mJ, E-S2Feat ANN 12.02 mJ and SNN 2.52 mJ "at 480x640"
(printed in the first code cell). Our figures at both 160x240 and 480x640, linear-only and all
categories, both conventions for the SNN, each with the counts it is made of (fp32 45 nm:
4.6 pJ per MAC, 0.9 pJ per AC).
"""),
    code("""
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
"""),
    code("""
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
        f"160x240 cost (the ECD crop), not 480x640.\\n\\n"
        f"**E-S2Feat ANN.** Ours costs {ann_160:.2f} mJ at 160x240 and {ann_640:.2f} mJ at "
        f"480x640, {ann_160 / se_160:.3f}x SuperEvent; the paper's ratio is "
        f"{PAPER_MJ['ann'] / PAPER_MJ['superevent']:.3f}x ({PAPER_MJ['ann']:.2f} mJ, which "
        f"matches neither of our sizes: {PAPER_MJ['ann'] / ann_160:.3f}x our 160x240 figure). "
        f"E-S2Feat is SuperEvent plus the semantic branch, so the difference lies in that "
        f"branch: ours adds {ann_160 - se_160:.2f} mJ, the paper's "
        f"{PAPER_MJ['ann'] - PAPER_MJ['superevent']:.2f} mJ. "
        f"The paper does not give the branch's layer sizes; ours were chosen to match its "
        f"parameter count ({models['ann'].params:,} against {PAPER_PARAMS_ANN / 1e6:.2f} M), "
        f"which fixes weights, not the resolution each layer runs at.\\n\\n"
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
"""),
    code(_FOOTER),
)

NOTEBOOKS: dict[str, list[tuple[str, str]]] = {
    "quantisation_error_vs_D": QUANTISATION,
    "spiking_activations": SPIKING,
    "energy_ann_vs_snn": ENERGY,
}


def build_notebook(name: str) -> nbformat.NotebookNode:
    """The notebook ``name`` (a key of :data:`NOTEBOOKS`), without outputs."""
    if name not in NOTEBOOKS:
        raise ValueError(f"unknown notebook {name!r}; expected one of {', '.join(NOTEBOOKS)}")
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {
        "name": KERNEL_NAME,
        "display_name": "Python 3",
        "language": "python",
    }
    nb.metadata["language_info"] = {"name": "python"}
    for kind, source in NOTEBOOKS[name]:
        if kind == "markdown":
            nb.cells.append(nbformat.v4.new_markdown_cell(source))
        else:
            nb.cells.append(nbformat.v4.new_code_cell(source))
    # Stable cell ids, so a rebuild without source changes gives the same file.
    for i, cell in enumerate(nb.cells):
        cell["id"] = f"{name[:20]}-{i:02d}"
    return nb


def execute_notebook(
    nb: nbformat.NotebookNode, timeout_s: int = CELL_TIMEOUT_S, cwd: Path = HERE
) -> nbformat.NotebookNode:
    """Run every cell of ``nb`` in a fresh ``python3`` kernel (in place); raise on a cell error."""
    client = NotebookClient(
        nb,
        timeout=timeout_s,
        kernel_name=KERNEL_NAME,
        resources={"metadata": {"path": str(cwd)}},
        record_timing=False,  # no per-cell timestamps: a rebuild without changes diffs clean
    )
    client.execute()
    return nb


def write_notebook(nb: nbformat.NotebookNode, path: Path) -> Path:
    """Write ``nb`` to ``path`` atomically (temporary file in the same folder + ``os.replace``)."""
    nbformat.validate(nb)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".ipynb")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            nbformat.write(nb, f)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; a notebook is a shared document
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "names", nargs="*", help=f"notebooks to build (default all): {list(NOTEBOOKS)}"
    )
    parser.add_argument("--timeout", type=int, default=CELL_TIMEOUT_S, help="per-cell timeout, s")
    args = parser.parse_args(argv)
    names = args.names or list(NOTEBOOKS)
    for name in names:
        if name not in NOTEBOOKS:
            parser.error(f"unknown notebook {name!r}; expected one of {', '.join(NOTEBOOKS)}")
    for name in names:
        start = time.perf_counter()
        nb = execute_notebook(build_notebook(name), args.timeout)
        path = write_notebook(nb, HERE / f"{name}.ipynb")
        print(f"{path}: executed in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
