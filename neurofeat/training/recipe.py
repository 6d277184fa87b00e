"""A training run's recipe: what defines its objective, recorded in every checkpoint it writes
and resolved, in one place, for the next run that starts from that checkpoint.

A :class:`Recipe` holds the loss configuration (descriptor similarity, loss weights, margins),
the training crop and, for SNNs, the conversion (D, gamma, sites), the bound calibration, the
spike-count regulariser and the distillation settings. ``None`` in a field means "not set".

:func:`resolve_recipe` is the one rule, used by ``neurofeat train``,
:func:`neurofeat.training.train` (through :func:`resolve_config`),
``benchmarks/pose.py`` and ``benchmarks/spiking.py``:

1. a field set explicitly (a flag, a ``TrainConfig`` argument) is honoured; where it differs
   from what the starting checkpoint records, one note says both values
   (``# --desc-similarity cosine: the checkpoint was trained with superevent``);
2. otherwise the checkpoint's recorded value is used (``--init CKPT``, ``--finetune``,
   ``--resume``), so that fine-tuning the shipped weights optimises the objective they were
   trained with;
3. otherwise the library default (:data:`DEFAULTS`). A checkpoint that records no recipe (made
   before recipes were recorded, or elsewhere) gets one note naming the defaults used.

``--resume`` refuses an explicit value that differs from the run's own checkpoint instead
(a run changes its objective only by starting afresh).

SNN-only fields (D, gamma, sites, calibration, spike penalty, distillation) are taken from a
checkpoint only when it is an SNN's: an ANN's recipe records them as None.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

__all__ = [
    "CONFIG_FIELDS",
    "LOSS_FIELDS",
    "resolve_config",
    "DEFAULTS",
    "FLAGS",
    "Recipe",
    "ResolvedRecipe",
    "UNKNOWN",
    "recipe_from_checkpoint",
    "resolve_recipe",
    "stored_recipe",
    "with_crop",
]


@dataclass(frozen=True)
class Recipe:
    """What defines a run's objective (module docstring); None = not set / not recorded.

    Attributes:
        desc_similarity: ``"cosine"`` or ``"superevent"``
            (:class:`neurofeat.training.losses.LossConfig`).
        lambda_desc, lambda_d, positive_margin, negative_margin, semantic_weight,
            desc_normalization: the other loss settings of ``LossConfig``.
        crop: training crop ``(h, w)``; ``random_crop``: random instead of centred.
        D, gamma, sites: SNN conversion; ``calibration_method``: how its bounds were set.
        spike_penalty: λ of the spike-count regulariser; ``spike_penalty_at``: where it counts
            (``"all"``, ``"active"``, ``"inactive"``); ``event_free_weight``: weight of the
            keypoint probability on event-free pixels.
        teacher, label_weight, distill_weight: distillation (teacher weights as given).
        gated: the network is activity-gated (:mod:`neurofeat.models.gating`), an architecture
            option of the ANN and the SNN alike; a checkpoint that records it loads gated;
            ``gate_threshold``: its cell threshold (the share of a cell's pixels that must be
            active).
    """

    desc_similarity: str | None = None
    lambda_desc: float | None = None
    lambda_d: float | None = None
    positive_margin: float | None = None
    negative_margin: float | None = None
    semantic_weight: float | None = None
    desc_normalization: str | None = None
    crop: tuple[int, int] | None = None
    random_crop: bool | None = None
    D: int | None = None
    gamma: float | None = None
    sites: str | None = None
    calibration_method: str | None = None
    spike_penalty: float | None = None
    spike_penalty_at: str | None = None
    event_free_weight: float | None = None
    teacher: str | None = None
    label_weight: float | None = None
    distill_weight: float | None = None
    gated: bool | None = None
    gate_threshold: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain values for a checkpoint (``crop`` as a list)."""
        out = asdict(self)
        if out["crop"] is not None:
            out["crop"] = [int(v) for v in out["crop"]]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Recipe:
        """The inverse of :meth:`to_dict`; unknown keys are ignored (a newer writer)."""
        known = {f.name for f in fields(cls)}
        values = {k: v for k, v in data.items() if k in known}
        if values.get("crop") is not None:
            values["crop"] = tuple(int(v) for v in values["crop"])
        return cls(**values)

    def set_fields(self) -> dict[str, Any]:
        """The fields that are not None."""
        return {k: v for k, v in asdict(self).items() if v is not None}


#: The library defaults (a fresh run, or a checkpoint that records no recipe).
DEFAULTS = Recipe(
    desc_similarity="cosine",
    lambda_desc=10.0,
    lambda_d=0.5,
    positive_margin=1.0,
    negative_margin=0.2,
    semantic_weight=1.0,
    desc_normalization="rows",
    crop=None,
    random_crop=False,
    D=32,
    gamma=0.1,
    sites="paper",
    calibration_method="max",
    spike_penalty=0.0,
    spike_penalty_at="all",
    event_free_weight=0.0,
    teacher=None,
    label_weight=1.0,
    distill_weight=1.0,
    gated=False,
    gate_threshold=0.2,  # neurofeat.models.gating.MIN_FRACTION
)

#: Fields only an SNN's checkpoint records (an ANN's recipe leaves them None).
SNN_FIELDS = (
    "D", "gamma", "sites", "calibration_method", "spike_penalty", "spike_penalty_at",
    "event_free_weight", "teacher", "label_weight", "distill_weight",
)  # fmt: skip

#: How each field is spelt on the ``neurofeat train`` command line, for the notes.
FLAGS = {
    "desc_similarity": "--desc-similarity",
    "lambda_desc": "lambda_desc",
    "lambda_d": "lambda_d",
    "positive_margin": "positive_margin",
    "negative_margin": "negative_margin",
    "semantic_weight": "semantic_weight",
    "desc_normalization": "desc_normalization",
    "crop": "--resolution",
    "random_crop": "--random-crop",
    "D": "--levels",
    "gamma": "gamma",
    "sites": "--spiking",
    "calibration_method": "--bound-method",
    "spike_penalty": "--spike-penalty",
    "spike_penalty_at": "--spike-penalty-at",
    "event_free_weight": "--event-free-weight",
    "teacher": "--teacher",
    "label_weight": "--label-weight",
    "distill_weight": "--distill-weight",
    "gated": "--gated",
    "gate_threshold": "--gate-threshold",
}

#: What :func:`recipe_from_checkpoint` returns for a checkpoint that records none.
UNKNOWN = None


@dataclass(frozen=True)
class ResolvedRecipe:
    """:func:`resolve_recipe`'s answer: every field set, the notes to print (one line each),
    and the recipe the checkpoint recorded (None if none or no checkpoint)."""

    recipe: Recipe
    notes: tuple[str, ...]
    stored: Recipe | None


def _shown(name: str, value: Any) -> str:
    if name == "crop":
        return "the largest crop" if value is None else f"{value[0]}x{value[1]}"
    if isinstance(value, bool):
        return "on" if value else "off"
    return "none" if value is None else f"{value:g}" if isinstance(value, float) else str(value)


def _said(name: str, value: Any) -> str:
    """The field as a command-line setting: ``--desc-similarity cosine``, ``--no-random-crop``."""
    flag = FLAGS[name]
    if isinstance(value, bool) and flag.startswith("--"):
        return flag if value else "--no-" + flag[2:]
    return f"{flag} {_shown(name, value)}"


def recipe_from_checkpoint(payload_recipe: Any, extra: Any, model_name: str) -> Recipe | None:
    """The recipe a checkpoint records: its ``recipe`` field, or, for trainer checkpoints
    written before that field existed, what their stored ``TrainConfig`` says (its loss and
    SNN settings; fields it lacked had the defaults of the time, which are :data:`DEFAULTS`);
    None where neither exists (unknown)."""
    if isinstance(payload_recipe, Mapping):
        return Recipe.from_dict(payload_recipe)
    config = extra.get("config") if isinstance(extra, Mapping) else None
    if not isinstance(config, Mapping) or extra.get("trainer") != "neurofeat.train":
        return UNKNOWN
    stored = {k: config.get(k, getattr(DEFAULTS, k)) for k in ("desc_similarity", "lambda_desc")}
    loss_defaults = {
        k: getattr(DEFAULTS, k)
        for k in ("lambda_d", "positive_margin", "negative_margin", "semantic_weight",
                  "desc_normalization")
    }  # fmt: skip
    snn = {}
    if model_name == "snn":
        snn = {k: config.get(k, getattr(DEFAULTS, k)) for k in SNN_FIELDS if k in config}
    return Recipe(**stored, **loss_defaults, **snn)


def resolve_recipe(
    explicit: Recipe,
    stored: Recipe | None,
    *,
    source: str | None,
    resume: bool = False,
    snn: bool = False,
) -> ResolvedRecipe:
    """The rule of the module docstring.

    Args:
        explicit: the fields the user set (others None).
        stored: the starting checkpoint's recipe (:func:`recipe_from_checkpoint`), None when
            it records none.
        source: the starting checkpoint as the user named it (``"shipped"``, a path), or None
            for a run that starts from no checkpoint (random weights): then only the defaults
            apply and nothing is said.
        resume: the checkpoint is the run's own (``--resume``): a differing explicit value is
            refused.
        snn: the run trains an SNN (its SNN fields are resolved; an ANN run leaves them None).

    Raises:
        ValueError: ``resume`` with an explicit value that differs from the checkpoint's
            (every differing field named with both values).
    """
    notes: list[str] = []
    values: dict[str, Any] = {}
    differing: list[str] = []
    recorded_as: dict[str, Any] = {}
    for f in fields(Recipe):
        name = f.name
        given, default = getattr(explicit, name), getattr(DEFAULTS, name)
        recorded = getattr(stored, name) if stored is not None and source is not None else None
        if resume and stored is not None and recorded is None:
            recorded = default  # a field added after the run's checkpoint: its default then
        recorded_as[name] = recorded
        if given is not None:
            values[name] = given
            if recorded is not None and given != recorded:
                differing.append(name)
        else:
            values[name] = recorded if recorded is not None else default
    if not values["gated"] and explicit.gate_threshold is not None:
        raise ValueError(
            f"--gate-threshold {explicit.gate_threshold:g} applies to a gated network; add "
            "--gated (or start from a gated checkpoint)"
        )
    if not snn:
        values.update({k: None for k in SNN_FIELDS})
        differing = [k for k in differing if k not in SNN_FIELDS]
    if resume and differing:
        diff = "; ".join(
            f"{FLAGS[k]}: checkpoint {_shown(k, recorded_as[k])}, now {_shown(k, values[k])}"
            for k in differing
        )
        raise ValueError(
            f"cannot resume from {source}: the objective differs ({diff}); resume with the "
            "checkpoint's settings, or start a new run (--overwrite)"
        )
    for name in differing:
        before = recorded_as[name]
        was = _said(name, before) if isinstance(before, bool) else _shown(name, before)
        notes.append(f"# {_said(name, values[name])}: the checkpoint was trained with {was}")
    if source is not None and stored is None and not resume:
        shown = ", ".join(
            _said(k, values[k])
            for k in ("desc_similarity", "crop", "random_crop")
            if getattr(explicit, k) is None
        )
        notes.append(
            f"# {source} records no training recipe; using the defaults"
            + (f" ({shown}, the loss weights and margins of LossConfig)" if shown else "")
        )
    return ResolvedRecipe(Recipe(**values), tuple(notes), stored)


def with_crop(recipe: Recipe, crop: tuple[int, int] | None, random_crop: bool) -> Recipe:
    """``recipe`` with the crop a dataset actually used (what a checkpoint records)."""
    return replace(recipe, crop=None if crop is None else tuple(crop), random_crop=random_crop)


def stored_recipe(weights: str | None) -> tuple[Recipe | None, str | None]:
    """``(recipe the weights record, how to name them)`` for a run starting from ``weights``
    (``"shipped"``, a checkpoint path, or ``"random"`` / None: no checkpoint, ``(None, None)``).

    Raises:
        FileNotFoundError, CheckpointError: an unreadable checkpoint.
    """
    from neurofeat.models.checkpoint import read_checkpoint_info
    from neurofeat.models.loading import RANDOM_WEIGHTS, SHIPPED_WEIGHTS, shipped_weights_path

    if weights is None or weights == RANDOM_WEIGHTS:
        return None, None
    path = shipped_weights_path() if weights == SHIPPED_WEIGHTS else weights
    name, recipe, extra = read_checkpoint_info(path)
    label = "the shipped weights" if weights == SHIPPED_WEIGHTS else str(weights)
    return recipe_from_checkpoint(recipe, extra, name), label


#: The TrainConfig fields that define the objective (and, for an SNN, its neurons).
LOSS_FIELDS = (
    "lambda_desc", "lambda_d", "positive_margin", "negative_margin", "semantic_weight",
    "desc_normalization", "desc_similarity",
)  # fmt: skip
CONFIG_FIELDS = (*LOSS_FIELDS, *SNN_FIELDS, "gated", "gate_threshold")


def resolve_config(
    config: Any, crop: tuple[int, int] | None = None, random_crop: bool | None = None
) -> tuple[Any, ResolvedRecipe]:
    """Set every recipe field of ``config`` (a :class:`~neurofeat.training.TrainConfig`) by
    :func:`resolve_recipe` from the checkpoint it starts from (``init_checkpoint``; resuming,
    ``out_dir/last.pt``), with ``crop`` / ``random_crop`` as the caller's explicit dataset
    settings (None = unset; the resolved values are ``resolved.recipe.crop`` /
    ``.random_crop`` for building the dataset). Returns the new config and the resolution,
    whose ``notes`` are the lines to say.

    Raises:
        ValueError: resuming with a different objective (both values named).
        FileNotFoundError, CheckpointError: an unreadable starting checkpoint.
    """
    if config.resume:
        path = config.checkpoint_path
        if not path.is_file():
            raise FileNotFoundError(f"cannot resume: no checkpoint at {path}")
        stored, source = stored_recipe(str(path))
    else:
        stored, source = stored_recipe(config.init_checkpoint)
    resolved = resolve_recipe(
        config.recipe(crop, random_crop), stored, source=source, resume=config.resume,
        snn=config.model == "snn",
    )  # fmt: skip
    values = {name: getattr(resolved.recipe, name) for name in CONFIG_FIELDS}
    return replace(config, **values), resolved
