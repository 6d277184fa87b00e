"""Checkpoints of the feature networks: atomic save, safe load, clear errors.

A checkpoint is one ``torch.save`` file holding only plain containers and tensors, so it loads with
``torch.load(weights_only=True)`` (no pickled code runs)::

    {
        "format": "neurofeat.checkpoint",
        "format_version": 1,
        "model_name": "superevent" | "ann" | "snn" | <user name>,
        "state_dict": {...},                  # model.state_dict()
        "neuron_bounds": {qualified name: {"attr": "x_max" | "y_max", "value": float}},
        "conversion": {"D": int, "gamma": float, "sites": str} | None,  # how an SNN was converted
        "architecture": {"semantic": "paper" | "compact"} | None,  # E-S2Feat's variant
        "recipe": {field: value} | None,   # what trained it (neurofeat.training.recipe)
        "extra": <user data: dict/list/str/int/float/bool/None/tensor, nested>,
    }

Neuron bounds are stored by name besides the state dict, because a calibrated bound is what makes
an SNN usable and it need not be a registered buffer.
"""

from __future__ import annotations

import errno
import os
import pickle
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from neurofeat.atomic import atomic_write
from neurons import MultiLevelNode

__all__ = [
    "CheckpointError",
    "CheckpointMismatchError",
    "LoadedCheckpoint",
    "save_checkpoint",
    "load_checkpoint",
    "read_checkpoint_info",
]

FORMAT = "neurofeat.checkpoint"
FORMAT_VERSION = 1
_BOUND_ATTRS = ("x_max", "y_max")
_MAX_LISTED = 8


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read: missing, corrupt, truncated or of another format."""


class CheckpointMismatchError(CheckpointError):
    """A checkpoint whose architecture does not match the model it is loaded into."""


@dataclass
class LoadedCheckpoint:
    """Result of :func:`load_checkpoint`.

    Attributes:
        model: the model with the checkpoint's weights and neuron bounds, in eval mode.
        model_name: the architecture name stored in the file.
        extra: the user data stored with :func:`save_checkpoint` (None if none).
        neuron_bounds: ``{qualified neuron name: bound}`` restored onto the model.
        recipe: the training recipe the file records
            (:class:`neurofeat.training.recipe.Recipe` fields), None if it records none.
    """

    model: nn.Module
    model_name: str
    extra: Any = None
    neuron_bounds: dict[str, float] = field(default_factory=dict)
    recipe: dict[str, Any] | None = None


def _multi_level_nodes(model: nn.Module) -> list[tuple[str, nn.Module]]:
    return [(n, m) for n, m in model.named_modules() if isinstance(m, MultiLevelNode)]


def _neuron_bounds(model: nn.Module) -> dict[str, dict[str, Any]]:
    bounds: dict[str, dict[str, Any]] = {}
    for name, module in _multi_level_nodes(model):
        attr = getattr(module, "bound_name", None)
        value = getattr(module, "bound", None)
        if attr in _BOUND_ATTRS and value is not None:
            bounds[name] = {"attr": attr, "value": float(value)}
    return bounds


def _conversion(model: nn.Module) -> dict[str, Any] | None:
    nodes = _multi_level_nodes(model)
    if not nodes:
        return None
    conv: dict[str, Any] = {}
    for _, module in nodes:
        if "D" not in conv and isinstance(getattr(module, "D", None), int):
            conv["D"] = int(module.D)
        if "gamma" not in conv and isinstance(getattr(module, "gamma", None), float):
            conv["gamma"] = float(module.gamma)
    sites = getattr(model, "spiking_sites", None)
    if isinstance(sites, str):
        conv["sites"] = sites
    return conv


def _architecture(model: nn.Module) -> dict[str, Any] | None:
    semantic = getattr(model, "semantic", None)
    return {"semantic": semantic} if isinstance(semantic, str) else None


def _stored_architecture(payload: dict[str, Any], path: Path) -> dict[str, Any]:
    """The build options of the stored network; files written before the field existed hold
    the compact semantic head (64 logits per 1/8 cell), recognised by that layer's shape."""
    arch = payload.get("architecture")
    if arch is None:
        weight = payload["state_dict"].get("semantic_head.out.conv.weight")
        if isinstance(weight, torch.Tensor) and weight.shape[0] == 64:
            return {"semantic": "compact"}
        return {}
    if not isinstance(arch, dict) or not isinstance(arch.get("semantic", ""), str):
        raise CheckpointError(f"checkpoint {path}: malformed field 'architecture': {arch!r}")
    return {k: v for k, v in arch.items() if k == "semantic"}


def _check_plain(value: Any, where: str) -> None:
    """Refuse data that ``torch.load(weights_only=True)`` could not read back."""
    if value is None or isinstance(value, (bool, int, float, str, torch.Tensor)):
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
        return
    if isinstance(value, Mapping):
        for k, v in value.items():
            if not isinstance(k, (str, int)):
                raise TypeError(f"{where} has a key {k!r} of type {type(k).__name__}; use str/int")
            _check_plain(v, f"{where}[{k!r}]")
        return
    raise TypeError(
        f"{where} is a {type(value).__name__}; checkpoint extra data may only hold "
        "dict/list/tuple/str/int/float/bool/None/torch.Tensor"
    )


def save_checkpoint(
    path: str | os.PathLike[str],
    model: nn.Module,
    *,
    model_name: str,
    extra: Mapping[str, Any] | None = None,
    recipe: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``model``'s weights, architecture name and neuron bounds to ``path`` atomically.

    The file is written to a temporary file in the same directory and moved into place with
    ``os.replace``, so a crash never leaves a half-written checkpoint under ``path``.

    Args:
        path: destination file; its directory must exist.
        model: the network to save.
        model_name: architecture name (``"superevent"``, ``"ann"``, ``"snn"`` for
            :func:`neurofeat.models.build_model` to rebuild it on load).
        extra: optional user data (e.g. epoch, metrics) of plain types and tensors.
        recipe: the training recipe (``Recipe.to_dict()``), so that a run starting from this
            file optimises the same objective unless told otherwise.

    Returns:
        The path written.

    Raises:
        TypeError: ``model`` is not a module or ``extra`` holds other types.
        ValueError: empty ``model_name`` or a missing directory.
    """
    if not isinstance(model, nn.Module):
        raise TypeError(f"model must be a torch.nn.Module, got {type(model)}")
    if not isinstance(model_name, str) or not model_name:
        raise ValueError(f"model_name must be a non-empty str, got {model_name!r}")
    _check_plain(extra, "extra")
    _check_plain(recipe, "recipe")
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise ValueError(f"cannot write checkpoint {path}: directory {directory} does not exist")
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model_name": model_name,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "neuron_bounds": _neuron_bounds(model),
        "conversion": _conversion(model),
        "architecture": _architecture(model),
        "recipe": None if recipe is None else dict(recipe),
        "extra": extra,
    }
    try:
        return atomic_write(path, lambda handle: torch.save(payload, handle))
    except RuntimeError as err:  # torch's zip writer reports a failed write as RuntimeError
        folder = Path(path).resolve().parent
        st = os.statvfs(folder)
        full = st.f_bavail * st.f_frsize < 64 * 2**20
        limit = _file_size_limit()
        kept = "the checkpoint was not written; the previous one, if any, is intact"
        if full:
            code, message = errno.ENOSPC, f"No space left on device ({kept})"
        elif limit is not None:
            code = errno.EFBIG
            message = (
                f"File too large: files are limited to {limit:,} bytes here, ulimit -f ({kept})"
            )
        else:
            code = errno.EIO
            message = f"the checkpoint could not be written ({str(err).splitlines()[0][:100]})"
        raise OSError(code, message, str(path)) from None


def _file_size_limit() -> int | None:
    """The process's file size limit in bytes (``ulimit -f``), None if unlimited."""
    try:
        import resource
    except ImportError:  # not on this platform
        return None
    soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    return None if soft == resource.RLIM_INFINITY else int(soft)


def _listed(keys: list[str]) -> str:
    shown = ", ".join(keys[:_MAX_LISTED])
    more = len(keys) - _MAX_LISTED
    return f"{shown} (+{more} more)" if more > 0 else shown


def _require(payload: dict[str, Any], key: str, kind: type | tuple[type, ...], path: Path) -> Any:
    if key not in payload:
        raise CheckpointError(f"checkpoint {path} has no field {key!r}")
    if not isinstance(payload[key], kind):
        raise CheckpointError(
            f"checkpoint {path}: field {key!r} is a {type(payload[key]).__name__}, expected {kind}"
        )
    return payload[key]


def _build(
    model_name: str, conversion: dict[str, Any] | None, arch: dict[str, Any], path: Path
) -> nn.Module:
    from .registry import build_model, model_names

    if model_name not in model_names():
        raise CheckpointError(
            f"checkpoint {path} holds model {model_name!r}, which neurofeat cannot build; "
            f"pass the model to load into, register it (neurofeat.models.register_model), or "
            f"use one of {', '.join(model_names())}"
        )
    options = {k: v for k, v in (conversion or {}).items() if k in ("D", "gamma", "sites")}
    if model_name != "snn":
        options = {}
    if model_name == "superevent":
        arch = {}
    try:
        return build_model(model_name, **options, **arch)
    except ValueError as exc:
        raise CheckpointError(f"checkpoint {path}: {exc}") from None


def _read_payload(path: Path) -> dict[str, Any]:
    """The checkpoint's dict, read with ``weights_only=True`` and checked to be ours."""
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint file not found: {path}")
    try:
        with warnings.catch_warnings():
            # torch warns (and suggests weights_only=False) on files holding pickled code;
            # the error below says what the user needs to know, in one line.
            warnings.simplefilter("ignore")
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            f"cannot read checkpoint {path}: it holds pickled objects other than tensors and "
            "plain containers, which are never loaded (a checkpoint is untrusted input); "
            "write checkpoints with neurofeat.models.checkpoint.save_checkpoint"
        ) from exc
    except Exception as exc:
        reason = str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__
        raise CheckpointError(
            f"cannot read checkpoint {path}: the file is corrupt, truncated or not a torch "
            f"checkpoint ({type(exc).__name__}: {reason})"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(
            f"{path} is not a neurofeat checkpoint (no 'format': {FORMAT!r} field); "
            "write checkpoints with neurofeat.models.checkpoint.save_checkpoint"
        )
    version = payload.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format_version {version!r}; this neurofeat reads "
            f"version {FORMAT_VERSION}"
        )
    return payload


def read_checkpoint_info(path: str | os.PathLike[str]) -> tuple[str, dict[str, Any] | None, Any]:
    """``(model_name, recipe, extra)`` of a checkpoint, without building its network.

    Raises:
        FileNotFoundError, CheckpointError: as :func:`load_checkpoint`.
    """
    path = Path(path)
    payload = _read_payload(path)
    recipe = payload.get("recipe")
    if recipe is not None and not isinstance(recipe, dict):
        raise CheckpointError(f"checkpoint {path}: malformed field 'recipe': {recipe!r}")
    return _require(payload, "model_name", str, path), recipe, payload.get("extra")


def load_checkpoint(
    path: str | os.PathLike[str], model: nn.Module | None = None
) -> LoadedCheckpoint:
    """Load a checkpoint written by :func:`save_checkpoint` (``torch.load(weights_only=True)``).

    Args:
        path: the checkpoint file.
        model: the module to load into. ``None`` builds the stored architecture with
            :func:`neurofeat.models.build_model` (an ``"snn"`` is rebuilt uncalibrated and gets
            its bounds from the file).

    Returns:
        :class:`LoadedCheckpoint` with the model in eval mode.

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointError: unreadable, corrupt or truncated file, or not a neurofeat checkpoint.
        CheckpointMismatchError: the architecture differs from ``model`` (the message names the
            missing, unexpected and mis-shaped parameter keys).
    """
    path = Path(path)
    payload = _read_payload(path)
    model_name = _require(payload, "model_name", str, path)
    state = _require(payload, "state_dict", dict, path)
    bounds = _require(payload, "neuron_bounds", dict, path)
    conversion = payload.get("conversion")

    if model is None:
        model = _build(model_name, conversion, _stored_architecture(payload, path), path)
    elif not isinstance(model, nn.Module):
        raise TypeError(f"model must be a torch.nn.Module or None, got {type(model)}")
    own_name = getattr(model, "model_name", None)
    names = f"checkpoint {path} holds a {model_name!r} model" + (
        f", the model is {own_name!r}" if own_name is not None else ""
    )
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    misshaped = sorted(
        f"{k} (checkpoint {tuple(state[k].shape)}, model {tuple(own[k].shape)})"
        for k in set(own) & set(state)
        if isinstance(state[k], torch.Tensor) and state[k].shape != own[k].shape
    )
    if missing or unexpected or misshaped:
        parts = []
        if missing:
            parts.append(f"missing keys: {_listed(missing)}")
        if unexpected:
            parts.append(f"unexpected keys: {_listed(unexpected)}")
        if misshaped:
            parts.append(f"mis-shaped keys: {_listed(misshaped)}")
        raise CheckpointMismatchError(f"{names}; the architectures differ: " + "; ".join(parts))
    from .registry import MODEL_NAMES

    if own_name in MODEL_NAMES and model_name in MODEL_NAMES and own_name != model_name:
        raise CheckpointMismatchError(f"{names}; load it into a {model_name!r} model instead")
    model.load_state_dict(state, strict=True)

    modules = dict(model.named_modules())
    restored: dict[str, float] = {}
    absent = sorted(name for name in bounds if name not in modules)
    if absent:
        raise CheckpointMismatchError(
            f"checkpoint {path} has neuron bounds for modules the model lacks: {_listed(absent)}"
        )
    for name, entry in bounds.items():
        if (
            not isinstance(entry, dict)
            or entry.get("attr") not in _BOUND_ATTRS
            or not isinstance(entry.get("value"), float)
        ):
            raise CheckpointError(f"checkpoint {path}: malformed neuron bound for {name!r}")
        module = modules[name]
        if getattr(module, "bound_name", None) != entry["attr"]:
            raise CheckpointMismatchError(
                f"checkpoint {path}: {name!r} has a {entry['attr']} bound, but the model's "
                f"module there is a {type(module).__name__}"
            )
        module.set_bound(entry["value"])
        restored[name] = entry["value"]
    model.eval()
    recipe = payload.get("recipe")
    if recipe is not None and not isinstance(recipe, dict):
        raise CheckpointError(f"checkpoint {path}: malformed field 'recipe': {recipe!r}")
    if recipe is not None and recipe.get("gated"):  # trained gated: it runs gated
        if not hasattr(model, "set_gated"):
            raise CheckpointError(f"checkpoint {path}: a gated recipe for a {model_name!r}")
        model.set_gated(True, threshold=recipe.get("gate_threshold"))
    return LoadedCheckpoint(model, model_name, payload.get("extra"), restored, recipe)
