# %% [markdown]
# # Spiking GELU and the tail-corrected spiking SiLU
#
# E-S2Feat replaces GELU (attention MLPs) and SiLU (FPN) by signed multi-level neurons (paper
# Sec. III-B). Each is a continuous approximation $Z$ quantised with step $\gamma$ into signed
# integer counts in $[-m, M]$:
#
# * spiking GELU: $Z_{wide}(x) = w_0 x + c\sqrt{x^2+\delta} + b_0 + \sum_j \kappa_j H(x/\sigma_j)$
#   (Eq. 4), counts $\mathrm{clip}(R(Z_{wide}/\gamma), -m_G, M_G)$ (Eq. 6-7);
# * spiking SiLU, tail-corrected wavelet (TCW): $\mathrm{SiLU}(x) = \mathrm{ReLU}(x) + r(|x|)$
#   (Eq. 8), only the bounded residual is fitted, $\hat r(u) = \sum_j \kappa_j
#   H((u-\mu_j)/\sigma_j)$
#   (Eq. 9), $Z_{TCW} = \mathrm{ReLU}(x) + \hat r(|x|)$ (Eq. 10), counts
#   $\mathrm{clip}(\lfloor Z_{TCW}/\gamma + 1/2\rfloor, -m_S, M_S)$ (Eq. 12-13);
#
# with the Mexican hat $H(u) = (1-u^2)e^{-u^2/2}$. This notebook measures, with the shipped
# fitted constants (`neurons.load_gelu_params`, `neurons.load_silu_params`): the continuous
# approximation error, the quantised error against $\gamma$, the spike ranges $m$ / $M$ (also at
# the sites of the calibrated network), and the tail argument of the paper: a finite wavelet
# expansion *without* the tail correction against TCW on $[-16, 16]$ and beyond.

# %%
import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F
from IPython.display import Markdown, display
from nbsetup import Figure, ran_for, show  # Agg backend, one torch thread, the notebook's clock
from scipy.optimize import least_squares

import neurons
from neurofeat.input.sample import load_sample
from neurofeat.workflows import load_model, spiking_sites
from neurons.functional import EPS_GELU, EPS_SILU, negative_count_range, positive_count_range

gelu_params = neurons.load_gelu_params()
silu_params = neurons.load_silu_params()
print("GELU (Eq. 4):", gelu_params)
print("SiLU TCW (Eq. 9):", silu_params)
print(f"eps_G = -min GELU = {EPS_GELU:.6f}, eps_S = -min SiLU = {EPS_SILU:.6f}")

# %% [markdown]
# ## 1. Continuous approximation error
#
# $Z_{wide}$ against GELU (erf form) and $Z_{TCW}$ against SiLU, evaluated in float64 with
# `neurons.z_wide` / `neurons.z_tcw` on $[-16, 16]$ (the paper's fitting range) and on wider
# intervals.

# %%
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

# %% [markdown]
# ## 2. Quantised error against $\gamma$
#
# The neurons themselves (`neurons.SpikingGELU(gamma, y_max)`, `neurons.SpikingSiLU(gamma,
# x_max)`) with a bound of 4 are run on a fine grid of $[-8, 4]$ (inside the positive bound, so
# only the rounding and the negative clip matter). Rounding to the nearest level costs at most
# $\gamma/2$; the measured maximum can exceed it only by the continuous error of section 1.

# %%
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

# %%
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

# %% [markdown]
# ## 3. Spike ranges $m$ and $M$
#
# $m = \max(1, \lceil \varepsilon/\gamma \rceil)$ covers the negative dip of the activation
# (Eq. 7, 13); $M = \lceil \mathrm{bound}/\gamma \rceil$ comes from the calibrated positive bound.
# The lowest output, $-m\gamma$, must reach $-\varepsilon$ so that negative clipping never bites.

# %%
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

# %% [markdown]
# ### At the sites of the calibrated network
#
# `load_model("snn", recording=rec, resolution=(160, 240))` converts the shipped E-S2Feat ANN
# (the library's default weights, what `neurofeat energy --model snn` profiles) and calibrates
# each site's bound on 4 MCTS surfaces of the sample recording at
# 160x240. The table lists each site's count range; one forward pass on another surface then
# shows how often the counts sit at the ends of their range (read from each neuron's
# `last_counts`).

# %%
rec = load_sample()
snn = load_model("snn", recording=rec, resolution=(160, 240))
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

# %%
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

# %% [markdown]
# ## 4. The tail: a finite wavelet expansion without tail correction against TCW
#
# The paper argues (Sec. III-B, spiking SiLU) that an approximation made of a linear term, a
# constant and finitely many wavelets cannot follow SiLU's two asymptotes (slope 1 at $+\infty$,
# slope 0 at $-\infty$): the wavelets decay, so far from 0 only the linear term is left, and
# more bases cannot remove that tail error. We fit such an expansion directly to SiLU on $[-16,
# 16]$,
#
# $$Z_{naive}(x) = w\,x + b + \sum_{j=1}^{B} \kappa_j H\!\left(\frac{x-\mu_j}{\sigma_j}\right),$$
#
# with free $w, b, \kappa_j, \mu_j, \sigma_j$ (least squares on a 0.05 grid,
# `scipy.optimize.least_squares`, at most 200 evaluations to keep the notebook fast), for $B = 3$
# (the TCW budget) and $B = 8$. The wavelet sum is evaluated with the library's
# `neurons.functional.tcw_residual` (the same Mexican-hat sum as Eq. 9, here applied to signed
# $x$). TCW is the shipped spiking-SiLU fit.

# %%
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

# %%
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

# %%
print(ran_for())
