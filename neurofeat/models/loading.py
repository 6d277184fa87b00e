"""The one model resolver: a network by name, with its weights said in words.

``load_model(name, weights=...)`` in the manner of timm's ``create_model``: every command and
workflow that needs a network asks this function, so which weights a name gets by default exists
in exactly one place (:data:`DEFAULT_WEIGHTS`):

* ``"shipped"`` (the default): ``ann`` and ``snn`` start from the E-S2Feat ANN trained on this
  project's CPU that ships with neurofeat (:func:`shipped_weights_path`); no SuperEvent weights
  ship, so ``superevent`` gets seeded random weights and its provenance says so;
* ``"random"``: seeded random weights (``seed``) for every network;
* a path: a :mod:`neurofeat.models.checkpoint` file (read with ``weights_only=True``). An
  ``snn`` accepts an SNN checkpoint (bounds included) or an ANN checkpoint, which it converts.

An ``snn`` not loaded from an SNN checkpoint is its ANN converted with ``D`` / ``gamma`` and
calibrated on ``calibrate_on``: MCTS batches ``[B, 10, H, W]``, or a function returning them (only
called when a calibration is needed).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .checkpoint import load_checkpoint
from .es2feat import convert_to_snn
from .gating import MIN_FRACTION
from .names import DEFAULT_WEIGHTS, RANDOM_WEIGHTS, SHIPPED_GATED_WEIGHTS, SHIPPED_WEIGHTS
from .registry import build_model, count_parameters, model_names

__all__ = [
    "DEFAULT_WEIGHTS",
    "RANDOM_WEIGHTS",
    "SHIPPED_ANN",
    "SHIPPED_ANN_RECIPE",
    "SHIPPED_GATED_SNN",
    "SHIPPED_GATED_WEIGHTS",
    "SHIPPED_WEIGHTS",
    "LoadedModel",
    "load_model",
    "prepare_model",
    "shipped_gated_snn_path",
    "shipped_weights_path",
]

SHIPPED_ANN = "es2feat_ann_sim.pt"
"""The shipped E-S2Feat ANN weights (``neurofeat/assets``), the default of ``ann`` and ``snn``."""

SHIPPED_ANN_RECIPE = (
    "trained on this project's CPU for 164 epochs on 6 simulated sequences with SuperEvent's "
    "descriptor similarity; reproduce with `python benchmarks/pose.py --epochs 164 --test 6 "
    "--perturbations 0 --threads 1 --desc-similarity superevent --export-weights FILE`; "
    "held-out AUC@5/10/20 48.7/66.0/79.5 (cosine similarity: 46.6/65.0/80.6; ORB "
    "39.7/52.1/61.7, benchmarks/README.md)"
)

SHIPPED_GATED_SNN = "es2feat_snn_gated_all4.pt"
"""The shipped activity-gated SNN (``neurofeat/assets``), ``weights="shipped-gated"``: the
shipped ANN converted with ``sites="all"``, D=4, fine-tuned gated as an SNN (4400 steps at a cell
threshold of 0.2, distilled from the ANN, the spike-count regulariser, for the last 1400 where the
gate is open, and a loss on keypoints at event-free pixels), run at a cell threshold of 0.25;
the command lines and its measured figures are in ``benchmarks/README.md``, "Activity gating".
"""

Batches = Iterable[torch.Tensor]


def shipped_weights_path() -> Path:
    """Where the shipped E-S2Feat ANN weights lie inside the installed package."""
    return Path(str(resources.files("neurofeat") / "assets" / SHIPPED_ANN))


def shipped_gated_snn_path() -> Path:
    """Where the shipped activity-gated SNN lies inside the installed package."""
    return Path(str(resources.files("neurofeat") / "assets" / SHIPPED_GATED_SNN))


@dataclass
class LoadedModel:
    """A network ready to run, with the provenance of its weights said in words and as fields.

    Attributes:
        name: ``"superevent"``, ``"ann"`` or ``"snn"``.
        model: the module, in eval mode.
        weights: where the weights came from (the shipped file, a checkpoint path, or the seed).
        calibration: how the SNN's neuron bounds were set (None for ANNs).
        origin: the same as fields, for JSON documents: ``{"weights": {"source": "shipped" |
            "shipped-gated" | "random" | "checkpoint", "file" | "seed" | "path": ...,
            "converted": bool},
            "calibration": None | {"source": "checkpoint"} | {"source": "calibrated",
            "method": ..., "batches": n, "D": ..., "sites": ...}}``.
    """

    name: str
    model: nn.Module
    weights: str
    calibration: str | None
    origin: dict[str, Any] = field(default_factory=dict)

    @property
    def params(self) -> int:
        return count_parameters(self.model)

    def header(self) -> dict[str, Any]:
        """``{"model", "params", "weights", "calibration"}`` with structured weights and
        calibration (each with its ``note`` in words), as every command's JSON carries them."""
        weights = {**self.origin.get("weights", {}), "note": self.weights}
        calibration = self.origin.get("calibration")
        if self.calibration is not None:
            calibration = {**(calibration or {}), "note": self.calibration}
        return {
            "model": self.name,
            "params": self.params,
            "weights": weights,
            "calibration": calibration,
        }


def _random(name: str, seed: int, shipped_asked: bool) -> tuple[nn.Module, str]:
    provenance = f"seeded random weights (seed {seed})"
    if shipped_asked:
        what = "SuperEvent" if name == "superevent" else repr(name)
        provenance += f"; no trained {what} weights ship"
    return build_model(name, seed=seed), provenance


def load_model(
    name: str,
    weights: str | os.PathLike[str] | None = DEFAULT_WEIGHTS,
    *,
    seed: int = 0,
    calibrate_on: Batches | Callable[[], Batches] | None = None,
    D: int = 32,
    gamma: float = 0.1,
    calibration_method: str = "max",
    calibration_note: str | None = None,
    sites: str = "paper",
    recording: object | None = None,
    resolution: tuple[int, int] = (480, 640),
    calibration_samples: int = 4,
    compile: bool = False,
    gated: bool = False,
    gate_threshold: float | None = None,
) -> LoadedModel:
    """Build ``name`` with the ``weights`` of the module docstring (None means the default).

    The one entry point to every network: ``load_model("snn")`` is the network ``neurofeat
    energy --model snn`` profiles (pass the same ``recording`` and ``resolution``), and
    ``load_model(name, "random")`` the seeded random architecture.

    Args:
        name: one of :data:`MODEL_NAMES`.
        weights: ``"shipped"``, ``"random"``, a checkpoint path, or ``"shipped-gated"``
            (``snn`` only): the gated SNN that ships, as it was trained (all sites, D=4, its
            bounds, gated at its threshold 0.25 unless ``gate_threshold`` says otherwise); the
            conversion and calibration arguments are not used for it.
        seed: seed of random weights.
        calibrate_on: for an ``snn`` converted here, the MCTS batches to calibrate its neuron
            bounds on, or a function that returns them.
        D, gamma, calibration_method, sites: conversion options of an ``snn`` converted here
            (``sites``: ``"paper"`` or ``"all"``, see :func:`neurofeat.models.convert_to_snn`).
        calibration_note: how ``calibrate_on`` was chosen, said in the provenance; default
            ``"<method> over <n> calibration batches"``.
        recording: without ``calibrate_on``, calibrate an SNN converted here on
            ``calibration_samples`` MCTS surfaces of this :class:`neurofeat.input.Recording` at
            ``resolution`` (height, width), spread over it before its last event
            (``recording.calibration_surfaces``), as the commands do.
        compile: return the network compiled for inference (:func:`neurofeat.models.optimize`).
        gated: gate the network by its input's event activity (E-S2Feat only, ANN or SNN:
            :mod:`neurofeat.models.gating`); an SNN converted here is calibrated gated, an SNN
            checkpoint keeps the bounds it holds.
        gate_threshold: with ``gated``, the share of a cell's pixels that must be active
            (None: a gated checkpoint's own, else ``gating.MIN_FRACTION``, 0.2).

    Raises:
        ValueError: unknown name, a checkpoint of another architecture, or an SNN to convert
            without ``calibrate_on``.
        FileNotFoundError: a checkpoint path that does not exist.
    """
    if gated and compile:
        raise ValueError("gated=True runs eagerly; it cannot be combined with compile=True")
    if gated and name not in ("ann", "snn"):
        raise ValueError(f"gated=True is an E-S2Feat option (ann, snn), not {name!r}'s")
    if weights == SHIPPED_GATED_WEIGHTS:  # always gated
        return _shipped_gated(name, compile, gate_threshold)
    if gate_threshold is not None and not gated:
        raise ValueError(f"gate_threshold={gate_threshold!r} needs gated=True")
    loaded = _load(
        name, weights, seed=seed, calibrate_on=calibrate_on, D=D, gamma=gamma,
        calibration_method=calibration_method, calibration_note=calibration_note, sites=sites,
        recording=recording, resolution=resolution, calibration_samples=calibration_samples,
        gated=gated, gate_threshold=gate_threshold,
    )  # fmt: skip
    if gated:
        loaded.origin["gated"] = True
        own = loaded.model.gate_threshold
        loaded.origin["gate_threshold"] = MIN_FRACTION if own is None else own
    if compile:
        from .inference import optimize

        loaded.model = optimize(loaded.model)
    return loaded


def _shipped_gated(name: str, compile: bool, gate_threshold: float | None) -> LoadedModel:
    """``load_model(name, "shipped-gated")``: the shipped gated SNN, as it was trained."""
    if name != "snn":
        raise ValueError(
            f"weights {SHIPPED_GATED_WEIGHTS!r} hold the gated spike-driven SNN; use them with "
            f"'snn', not {name!r}"
        )
    if compile:
        raise ValueError("the shipped gated SNN runs eagerly; it cannot be combined with compile")
    model = load_checkpoint(shipped_gated_snn_path()).model.eval()
    if gate_threshold is not None:
        model.set_gated(True, threshold=gate_threshold)
    origin = {
        "weights": {"source": SHIPPED_GATED_WEIGHTS, "file": SHIPPED_GATED_SNN, "converted": False},
        "calibration": {"source": "checkpoint"},
        "gated": True,
        "gate_threshold": model.gate_threshold,
    }
    provenance = (
        f"the activity-gated SNN shipped with neurofeat ({SHIPPED_GATED_SNN}: all sites, D=4, "
        "fine-tuned gated, benchmarks/README.md 'Activity gating')"
    )
    return LoadedModel(name, model, provenance, "bounds from the checkpoint", origin)


def _load(
    name: str,
    weights: str | os.PathLike[str] | None,
    *,
    seed: int,
    calibrate_on: Batches | Callable[[], Batches] | None,
    D: int,
    gamma: float,
    calibration_method: str,
    calibration_note: str | None,
    sites: str,
    recording: object | None,
    resolution: tuple[int, int],
    calibration_samples: int,
    gated: bool,
    gate_threshold: float | None = None,
) -> LoadedModel:
    """:func:`load_model` without the compile step; ``gated`` gates the network before an SNN
    is converted from it, so that its calibration sees gated activations."""
    if recording is not None and calibrate_on is None:
        calibrate_on, note = _recording_calibration(
            recording, resolution, calibration_samples, calibration_method
        )
        calibration_note = calibration_note or note
    if name not in model_names():
        raise ValueError(f"unknown model {name!r}; expected one of {', '.join(model_names())}")
    weights = DEFAULT_WEIGHTS if weights is None else weights
    ann_name = "ann" if name == "snn" else name
    if weights == RANDOM_WEIGHTS or (weights == SHIPPED_WEIGHTS and ann_name != "ann"):
        ann, provenance = _random(ann_name, seed, weights == SHIPPED_WEIGHTS)
        origin: dict[str, Any] = {"source": RANDOM_WEIGHTS, "seed": seed}
    elif weights == SHIPPED_WEIGHTS:
        ann = load_checkpoint(shipped_weights_path()).model
        provenance = f"trained weights shipped with neurofeat ({SHIPPED_ANN}: {SHIPPED_ANN_RECIPE})"
        origin = {"source": SHIPPED_WEIGHTS, "file": SHIPPED_ANN}
    else:
        path = Path(weights)
        if not path.is_file():
            raise FileNotFoundError(f"checkpoint for {name!r} not found: {path}")
        loaded = load_checkpoint(path)
        if loaded.model_name == name:
            stored = getattr(loaded.model, "spiking_sites", "paper")
            if name == "snn" and stored != sites:
                raise ValueError(
                    f"checkpoint {path} holds an SNN converted with sites={stored!r}, not "
                    f"{sites!r}; pass --spiking {stored}, or convert its ANN again"
                )
            calibration = "bounds from the checkpoint" if name == "snn" else None
            origin = {
                "weights": {"source": "checkpoint", "path": str(path), "converted": False},
                "calibration": {"source": "checkpoint"} if name == "snn" else None,
            }
            if gated:
                loaded.model.set_gated(True, threshold=gate_threshold)
            return LoadedModel(name, loaded.model.eval(), f"checkpoint {path}", calibration, origin)
        if loaded.model_name != ann_name:
            raise ValueError(
                f"checkpoint {path} holds a {loaded.model_name!r} network, not {name!r}; "
                f"pass --model {loaded.model_name}"
            )
        ann, provenance = loaded.model, f"checkpoint {path} (an ANN, converted)"
        origin = {"source": "checkpoint", "path": str(path)}
    ann.eval()
    if gated:
        ann.set_gated(True, threshold=gate_threshold)  # the SNN is calibrated gated
    if name != "snn":
        return LoadedModel(name, ann, provenance, None, {"weights": origin, "calibration": None})
    batches = calibrate_on() if callable(calibrate_on) else calibrate_on
    if batches is None:
        raise ValueError(
            "an SNN not loaded from an SNN checkpoint is converted from its ANN and needs MCTS "
            "batches to calibrate its neuron bounds on (calibrate_on=...), or a recording to "
            "take them from (recording=..., resolution=...)"
        )
    batches = list(batches)
    model = convert_to_snn(ann, batches, D=D, gamma=gamma, method=calibration_method, sites=sites)
    note = calibration_note or f"{calibration_method} over {len(batches)} calibration batches"
    calibrated = {
        "source": "calibrated",
        "method": calibration_method,
        "batches": len(batches),
        "D": D,
        "gamma": gamma,
        "sites": sites,
    }
    origin = {"weights": {**origin, "converted": True}, "calibration": calibrated}
    return LoadedModel("snn", model, provenance, note, origin)


def _recording_calibration(
    recording: Any, resolution: tuple[int, int], samples: int, method: str
) -> tuple[Callable[[], list[torch.Tensor]], str]:
    """``calibrate_on`` and the note of an SNN calibrated on ``samples`` MCTS surfaces of
    ``recording`` (made only when an SNN is converted)."""

    def batches() -> list[torch.Tensor]:
        surfaces = recording.calibration_surfaces(samples, resolution)
        return [s[None] for s in surfaces]

    place = _calibration_place(recording, samples, resolution)
    return batches, f"{method} over {samples} MCTS surfaces of {place}"


def prepare_model(name: str, **kwargs: Any) -> LoadedModel:
    """Deprecated (0.1): :func:`load_model` takes ``recording=`` and ``resolution=`` itself."""
    import warnings

    warnings.warn(
        "prepare_model is load_model now: load_model(name, weights, recording=..., resolution=...)",
        DeprecationWarning,
        stacklevel=2,
    )
    return load_model(name, **kwargs)


def _calibration_place(recording: Any, count: int, resolution: tuple[int, int]) -> str:
    """Where the calibration surfaces lie, said plainly when they coincide with the profiled
    one (the last event's)."""
    times = recording.calibration_times(count)
    t_first, t_last = recording.t_range_us
    where = f"{recording.source} at {resolution[0]}x{resolution[1]}"

    def at(t: int) -> str:  # from the recording's first event: cameras count Unix microseconds
        return f"{(t - t_first) / 1e6:.3f}"

    if all(t == t_last for t in times):
        return (
            f"{where}, all at its last event ({at(t_last)} s from the first): the recording spans "
            "one timestamp, so they coincide with the profiled input"
        )
    span = at(times[0]) if len(times) == 1 else f"{at(times[0])}..{at(times[-1])}"
    return (
        f"{where}, at {span} s from its first event, before the profiled input at its last "
        f"event ({at(t_last)} s)"
    )
