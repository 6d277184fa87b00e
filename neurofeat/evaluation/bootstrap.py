"""Confidence intervals of pose AUCs by a paired bootstrap over pairs.

A few dozen pairs cannot tell a 1-point AUC gap from chance: one pair that fails moves AUC@5
by up to 100 / n points. Every method is scored on the same pairs, so the question "is the SNN
within a point of the ANN" is about the *paired* difference: resample the pairs with
replacement (the same draw for every method), compute each method's AUC on the draw and the
difference to the reference method's, and take the percentile interval over draws:

.. math::

    \\mathrm{CI}_{95}(\\Delta) = [q_{2.5}, q_{97.5}]\\{\\mathrm{AUC}_m(P^*_b) -
        \\mathrm{AUC}_{ref}(P^*_b)\\}_{b=1..B}.

Pairs that are hard for one method are usually hard for the other, so the paired interval of
the difference is much narrower than the two AUCs' own intervals would suggest.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
import torch

from neurofeat.evaluation.pose import pose_auc

__all__ = ["PAIR_KEY", "bootstrap_auc", "format_bootstrap", "perturbed_weights"]

#: The columns that identify a pair across methods.
PAIR_KEY = ("sequence", "ref", "query")
THRESHOLDS = (5.0, 10.0, 20.0)


def _errors_by_method(pairs: pd.DataFrame) -> tuple[list[str], np.ndarray]:
    """``(methods, errors[method, pair, draw])`` with the pairs aligned across methods; ``draw``
    is the RANSAC draw (``ransac_draw``; one draw for a table without that column)."""
    missing = [c for c in (*PAIR_KEY, "method", "rotation_error_deg") if c not in pairs.columns]
    if missing:
        raise ValueError(f"bootstrap_auc: the pairs table lacks the column(s) {missing}")
    key = [*PAIR_KEY, "ransac_draw"] if "ransac_draw" in pairs.columns else list(PAIR_KEY)
    methods = list(dict.fromkeys(pairs["method"]))
    keyed = {m: g.set_index(key)["rotation_error_deg"]
             for m, g in pairs.groupby("method", sort=False)}  # fmt: skip
    first = keyed[methods[0]]
    for m, errs in keyed.items():
        if errs.index.has_duplicates or set(errs.index) != set(first.index):
            raise ValueError(
                f"bootstrap_auc: methods {methods[0]!r} and {m!r} were not scored on the same "
                f"pairs and RANSAC draws ({len(first)} and {len(errs)} rows); a paired bootstrap "
                "needs one protocol for all"
            )
    if "ransac_draw" not in key:
        return methods, np.stack([keyed[m].loc[first.index].to_numpy(dtype=float)[:, None]
                                  for m in methods])  # fmt: skip
    # [pair, draw] per method, the pairs in the first method's order (unique keeps it)
    order = first.index.droplevel("ransac_draw").unique()
    grids = [keyed[m].unstack("ransac_draw").loc[order].to_numpy(dtype=float) for m in methods]
    if np.isnan(grids[0]).any():
        raise ValueError("bootstrap_auc: the pairs do not share one set of RANSAC draws")
    return methods, np.stack(grids)


def bootstrap_auc(
    pairs: pd.DataFrame,
    n: int = 2000,
    seed: int = 0,
    reference: str | None = None,
    level: float = 0.95,
    thresholds: Sequence[float] = THRESHOLDS,
) -> pd.DataFrame:
    """Percentile intervals of every method's AUC and of its paired difference to ``reference``.

    Args:
        pairs: per-pair rows of several methods (:attr:`EvalResult.pairs`: ``sequence``,
            ``method``, ``ref``, ``query``, ``rotation_error_deg``), scored on the same pairs.
            With several RANSAC draws per pair (``ransac_draw``) a pair is resampled with all
            its draws, and an AUC is the mean of the draws' AUCs.
        n: bootstrap draws.
        seed: seed of the draws.
        reference: the method differences are taken to (None: no difference columns).
        level: coverage of the intervals.
        thresholds: AUC thresholds in degrees.

    Returns:
        One row per method: ``method``, ``pairs``, and per threshold ``τ`` (5, 10, 20) the
        columns ``auc@τ``, ``auc@τ_lo``, ``auc@τ_hi`` and, with ``reference``, ``diff@τ``
        (method - reference on all pairs), ``diff@τ_lo``, ``diff@τ_hi``. AUCs in [0, 1].

    Raises:
        ValueError: ``n`` < 1, ``level`` outside (0, 1), an unknown ``reference``, or methods
            scored on different pairs.
    """
    if int(n) < 1:
        raise ValueError(f"bootstrap_auc(n={n}): expected at least one draw")
    if not 0.0 < level < 1.0:
        raise ValueError(f"bootstrap_auc(level={level}): expected a coverage in (0, 1)")
    methods, errors = _errors_by_method(pairs)
    if reference is not None and reference not in methods:
        raise ValueError(f"bootstrap_auc(reference={reference!r}): not one of {methods}")
    taus = [float(t) for t in thresholds]
    n_pairs = errors.shape[1]

    def aucs(err: np.ndarray) -> np.ndarray:  # [method, tau]: the mean of the draws' AUCs
        return np.array([[np.mean([pose_auc(e[:, d], taus)[t] for d in range(e.shape[1])])
                          for t in taus] for e in err])  # fmt: skip

    full = aucs(errors)
    rng = np.random.default_rng(seed)
    draws = np.empty((int(n), len(methods), len(taus)))
    for b in range(int(n)):
        draws[b] = aucs(errors[:, rng.integers(0, n_pairs, n_pairs)])
    q = [(1 - level) / 2 * 100, (1 + level) / 2 * 100]
    lo, hi = np.percentile(draws, q, axis=0)
    rows = []
    for i, m in enumerate(methods):
        row: dict[str, object] = {"method": m, "pairs": n_pairs}
        for j, t in enumerate(taus):
            tag = f"{t:g}"
            row[f"auc@{tag}"] = full[i, j]
            row[f"auc@{tag}_lo"], row[f"auc@{tag}_hi"] = lo[i, j], hi[i, j]
        if reference is not None:
            r = methods.index(reference)
            diff = draws[:, i] - draws[:, r]
            d_lo, d_hi = np.percentile(diff, q, axis=0)
            for j, t in enumerate(taus):
                tag = f"{t:g}"
                row[f"diff@{tag}"] = full[i, j] - full[r, j]
                row[f"diff@{tag}_lo"], row[f"diff@{tag}_hi"] = d_lo[j], d_hi[j]
        rows.append(row)
    out = pd.DataFrame(rows)
    out.attrs.update({"draws": int(n), "seed": int(seed), "level": level, "reference": reference})
    return out


def format_bootstrap(table: pd.DataFrame) -> str:
    """The intervals as text, AUC in points: ``48.7 [42.1, 55.0]`` and, against the reference,
    ``-1.2 [-3.0, +0.6]``."""
    taus = [c[4:] for c in table.columns if c.startswith("auc@") and c.count("_") == 0]
    level = table.attrs.get("level", 0.95)
    ref = table.attrs.get("reference")
    head = f"{'method':<14}" + "".join(f"{'AUC@' + t:>22}" for t in taus)
    if ref is not None:
        head += "".join(f"{'- ' + ref + ' @' + t:>24}" for t in taus)
    lines = [
        f"paired bootstrap over {int(table['pairs'].iloc[0])} pairs, "
        f"{table.attrs.get('draws', '?')} draws, {100 * level:g} % intervals (points)",
        head,
    ]
    for _, r in table.iterrows():
        cells = "".join(
            f"{100 * r[f'auc@{t}']:>8.2f} [{100 * r[f'auc@{t}_lo']:5.1f},"
            f"{100 * r[f'auc@{t}_hi']:5.1f}]"
            for t in taus
        )
        if ref is not None:
            cells += "".join(
                f"{100 * r[f'diff@{t}']:>+9.2f} [{100 * r[f'diff@{t}_lo']:+5.1f},"
                f"{100 * r[f'diff@{t}_hi']:+5.1f}]"
                for t in taus
            )
        lines.append(f"{r['method']:<14}{cells}")
    return "\n".join(lines)


def perturbed_weights(model: torch.nn.Module, draw: int, rel: float = 1e-6) -> torch.nn.Module:
    """A copy of ``model`` with every weight scaled by ``1 + rel * N(0, 1)`` (about 10 float32
    ulps at 1e-6), seeded by ``draw``: how much of an AUC is floating-point chance."""
    import copy

    out = copy.deepcopy(model)
    gen = torch.Generator().manual_seed(int(draw))
    with torch.no_grad():
        for p in out.parameters():
            p.mul_(1 + rel * torch.randn(p.shape, generator=gen))
    return out
