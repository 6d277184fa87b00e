"""The library functions behind the command line, callable from notebooks too.

Each ``neurofeat`` command is a thin layer over one of these:

* :func:`prepare_model` — a network by name, with the trained E-S2Feat weights that ship with
  neurofeat, checkpoint weights or seeded random weights; an SNN calibrated on MCTS surfaces of a
  recording;
* :func:`energy_document` — the ``neurofeat energy`` report (counts, firing statistics, pJ/mJ);
* :func:`firing_rate_table` — the ``neurofeat firing-rates`` report;
* :func:`model_info` — parameters per part and the spiking sites (``neurofeat info``);
* :func:`detect_and_match` / :func:`draw_matches` — ``neurofeat detect``.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn

import energy
from neurofeat.checkpoint import load_checkpoint
from neurofeat.keypoints import detect_keypoints, sample_descriptors
from neurofeat.matching import mutual_nearest_neighbours
from neurofeat.models import (
    MODEL_NAMES,
    build_model,
    convert_to_snn,
    count_parameters,
    parameter_breakdown,
)
from neurofeat.recording import Recording
from neurons import MultiLevelNode

__all__ = [
    "DEFAULT_RESOLUTION",
    "PreparedModel",
    "Matches",
    "detect_and_match",
    "draw_matches",
    "energy_document",
    "firing_rate_table",
    "model_info",
    "prepare_model",
    "spiking_sites",
    "trained_ann_path",
    "RANDOM_WEIGHTS",
    "TRAINED_ANN",
]

DEFAULT_RESOLUTION: tuple[int, int] = (480, 640)
"""``neurofeat energy``'s default input size (EDS / DSEC sensors), height x width."""

RANDOM_WEIGHTS = "random"
"""``weights=`` value (and ``--weights random``) for seeded random weights."""

TRAINED_ANN = "es2feat_ann_sim.pt"
"""The shipped E-S2Feat ANN weights (``neurofeat/assets``), the default of ``ann`` and ``snn``."""

TRAINED_ANN_RECIPE = (
    "trained on this project's CPU for 164 epochs on 6 simulated sequences; reproduce with "
    "`python benchmarks/pose.py --epochs 164 --test 6 --perturbations 0 --export-weights FILE`; "
    "held-out AUC@5/10/20 47.2/63.3/77.3 (ORB 39.7/52.1/61.7, benchmarks/README.md)"
)


def trained_ann_path() -> Path:
    """Where the shipped E-S2Feat ANN weights lie inside the installed package."""
    return Path(str(resources.files("neurofeat") / "assets" / TRAINED_ANN))


@dataclass
class PreparedModel:
    """A network ready to run, with the provenance of its weights said in words.

    Attributes:
        name: ``"superevent"``, ``"ann"`` or ``"snn"``.
        model: the module, in eval mode.
        weights: where the weights came from (a checkpoint path, or the seed).
        calibration: how the SNN's neuron bounds were set (None for ANNs).
    """

    name: str
    model: nn.Module
    weights: str
    calibration: str | None

    @property
    def params(self) -> int:
        return count_parameters(self.model)


def prepare_model(
    name: str,
    *,
    recording: Recording | None = None,
    resolution: tuple[int, int] = DEFAULT_RESOLUTION,
    weights: str | None = None,
    seed: int = 0,
    calibration_samples: int = 4,
    D: int = 32,
    gamma: float = 0.1,
    calibration_method: str = "max",
) -> PreparedModel:
    """Build ``name`` with the shipped trained weights, checkpoint ``weights`` or seeded random
    weights.

    ``weights=None``: ``"ann"`` and ``"snn"`` start from the trained E-S2Feat ANN that ships
    with neurofeat (:data:`TRAINED_ANN`, see :data:`TRAINED_ANN_RECIPE`); no SuperEvent weights
    ship, so ``"superevent"`` gets seeded random weights. ``weights="random"``: seeded random
    weights (``seed``) for every network. An ``"snn"`` not loaded from a checkpoint is its ANN
    converted and calibrated on ``calibration_samples`` MCTS surfaces of ``recording`` at
    ``resolution``, spread over the recording before its last event
    (:meth:`Recording.calibration_surfaces`).

    Raises:
        ValueError: unknown name, a checkpoint of another architecture, or an SNN to calibrate
            without a recording.
    """
    if name not in MODEL_NAMES:
        raise ValueError(f"unknown model {name!r}; expected one of {', '.join(MODEL_NAMES)}")
    if weights is not None and weights != RANDOM_WEIGHTS:
        loaded = load_checkpoint(weights)
        if loaded.model_name != name:
            raise ValueError(
                f"checkpoint {weights} holds a {loaded.model_name!r} network, not {name!r}; "
                f"pass --model {loaded.model_name}"
            )
        calibration = "bounds from the checkpoint" if name == "snn" else None
        return PreparedModel(name, loaded.model.eval(), f"checkpoint {weights}", calibration)
    if weights is None and name != "superevent":
        ann = load_checkpoint(trained_ann_path()).model.eval()
        provenance = f"trained weights shipped with neurofeat ({TRAINED_ANN}: {TRAINED_ANN_RECIPE})"
    else:
        ann = build_model("ann" if name == "snn" else name, seed=seed)
        provenance = f"seeded random weights (seed {seed})"
        if weights is None:
            provenance += "; no trained SuperEvent weights ship"
    if name != "snn":
        return PreparedModel(name, ann, provenance, None)
    if recording is None:
        raise ValueError("an SNN without a checkpoint needs a recording to calibrate on")
    batches = [s[None] for s in recording.calibration_surfaces(calibration_samples, resolution)]
    model = convert_to_snn(ann, batches, D=D, gamma=gamma, method=calibration_method)
    calibration = (
        f"{calibration_method} over {calibration_samples} MCTS surfaces of {recording.source} "
        f"at {resolution[0]}x{resolution[1]}, before its last event (the profiled input is not "
        "among them)"
    )
    return PreparedModel("snn", model, provenance, calibration)


def spiking_sites(model: nn.Module) -> pd.DataFrame:
    """One row per multi-level neuron: name, type, count range, step and bound."""
    rows = []
    for name, m in model.named_modules():
        if isinstance(m, MultiLevelNode):
            bound_attr = "y_max" if hasattr(m, "y_max") else "x_max"
            bound = getattr(m, bound_attr, None)
            rows.append(
                {
                    "name": name,
                    "type": type(m).__name__,
                    "count_min": m.count_min if bound is not None else None,
                    "count_max": m.count_max if bound is not None else None,
                    "step": m.step if bound is not None else None,
                    "bound": bound_attr,
                    "bound_value": None if bound is None else float(bound),
                }
            )
    return pd.DataFrame(
        rows, columns=["name", "type", "count_min", "count_max", "step", "bound", "bound_value"]
    )


def model_info(prepared: PreparedModel) -> dict[str, Any]:
    """Parameters per part and the spiking sites with their levels, step and bound."""
    sites = spiking_sites(prepared.model)
    return {
        "model": prepared.name,
        "weights": prepared.weights,
        "calibration": prepared.calibration,
        "params": parameter_breakdown(prepared.model),
        "spiking_sites": sites.astype(object).where(sites.notna(), None).to_dict("records"),
        "spiking_sites_by_type": sites["type"].value_counts().to_dict() if len(sites) else {},
    }


def energy_document(
    prepared: PreparedModel,
    report: energy.EnergyReport,
    resolution: tuple[int, int],
    cost_preset: str,
    source: str,
) -> dict[str, Any]:
    """The ``neurofeat energy`` JSON: model metadata, totals, per-layer counts and energy.

    ``layers`` has one row per module (qualified name) with its summed counts and energy;
    ``ops`` keeps the finer rows (module, operator, category, input kind) of the report.
    """
    doc = report.to_dict()
    by_layer = report.by_layer()
    layers = by_layer.astype(object).where(by_layer.notna(), None).to_dict("records")
    return {
        "model": prepared.name,
        "resolution": [int(resolution[0]), int(resolution[1])],
        "params": prepared.params,
        "weights": prepared.weights,
        "calibration": prepared.calibration,
        "input": source,
        "cost_preset": cost_preset,
        "recipe": report.recipe,
        "convention": report.convention,
        "include": doc["include"],
        "costs": doc["costs"],
        "totals": doc["totals"],
        "layers": layers,
        "ops": doc["layers"],
        "firing": doc["firing"],
        "unknown_ops": doc["unknown_ops"],
        "analog_sources": doc["analog_sources"],
    }


def firing_rate_table(report: energy.EnergyReport) -> pd.DataFrame:
    """Per neuron layer: count range, mean count, mean count per level, fraction fired."""
    cols = [
        "name",
        "neuron_type",
        "count_min",
        "count_max",
        "elements",
        "mean_count",
        "mean_abs_count",
        "mean_count_per_level",
        "fired_fraction",
    ]
    return report.firing[[c for c in cols if c in report.firing.columns]].copy()


@dataclass
class Matches:
    """Keypoints of two surfaces and their mutual-nearest-neighbour matches.

    Attributes:
        xy0, xy1: ``[N0, 2]`` / ``[N1, 2]`` keypoints, ``(x, y)`` = (column, row).
        pairs: ``[M, 2]`` indices into ``xy0`` and ``xy1``.
        t_ref_us: the two reference times.
    """

    xy0: np.ndarray
    xy1: np.ndarray
    pairs: np.ndarray
    t_ref_us: tuple[int, int]


def detect_and_match(
    model: nn.Module,
    surface0: torch.Tensor,
    surface1: torch.Tensor,
    *,
    top_k: int | None = None,
    t_ref_us: tuple[int, int] = (0, 0),
) -> Matches:
    """Keypoints (5x5 NMS, top-k) and mutual-NN matches between two MCTS surfaces ``[10, H, W]``."""
    with torch.no_grad():
        out = model(torch.stack([surface0, surface1]))
    kps, descs = [], []
    for i in range(2):
        kp = detect_keypoints(out["prob"][i], top_k=top_k)
        kps.append(kp.xy)
        descs.append(sample_descriptors(out["desc"][i], kp.xy))
    pairs = mutual_nearest_neighbours(descs[0], descs[1])
    return Matches(
        kps[0].numpy(),
        kps[1].numpy(),
        pairs.cpu().numpy(),
        t_ref_us,
    )


def event_frame(surface: torch.Tensor | np.ndarray) -> np.ndarray:
    """A BGR uint8 picture of an MCTS surface: positive events red, negative blue (10 ms window)."""
    s = surface.numpy() if isinstance(surface, torch.Tensor) else surface
    k = s.shape[0] // 2
    window = min(2, k - 1)  # the 10 ms channel of the default windows
    neg, pos = s[window], s[k + window]
    img = np.full((*neg.shape, 3), 255, dtype=np.float32)
    img[..., 1] -= 255 * np.maximum(neg, pos)
    img[..., 2] -= 255 * neg  # blue stays where negative events are
    img[..., 0] -= 255 * pos  # red stays where positive events are
    return np.clip(img, 0, 255).astype(np.uint8)


def draw_matches(surface0: torch.Tensor, surface1: torch.Tensor, matches: Matches) -> np.ndarray:
    """The two event frames side by side, keypoints as circles, matches as lines (BGR uint8)."""
    import cv2

    left, right = event_frame(surface0), event_frame(surface1)
    width = left.shape[1]
    canvas = np.concatenate([left, right], axis=1)
    for xy, dx in ((matches.xy0, 0), (matches.xy1, width)):
        for x, y in xy:
            # OpenCV points are (x, y) = (column, row), as ours.
            cv2.circle(canvas, (int(round(x)) + dx, int(round(y))), 2, (0, 160, 0), 1)
    rng = np.random.default_rng(0)
    for i0, i1 in matches.pairs:
        colour = tuple(int(c) for c in rng.integers(0, 200, size=3))
        p0 = matches.xy0[i0]
        p1 = matches.xy1[i1]
        cv2.line(
            canvas,
            (int(round(p0[0])), int(round(p0[1]))),
            (int(round(p1[0])) + width, int(round(p1[1]))),
            colour,
            1,
            cv2.LINE_AA,
        )
    return canvas
