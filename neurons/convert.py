"""ANN -> SNN conversion by module-specific activation replacement (paper Sec. III-B)."""

from __future__ import annotations

import copy
import fnmatch
from collections.abc import Callable, Mapping

from spikingjelly.activation_based import functional as sj_functional
from torch import nn

from .gelu import SpikingGELU
from .msf import MSFNode
from .silu import SpikingSiLU

__all__ = ["convert", "default_mapping"]

Factory = Callable[[nn.Module], nn.Module]


def default_mapping(D: int = 32, gamma: float = 0.1) -> dict[type, Factory]:
    """ReLU -> ``MSFNode(D)``, GELU -> ``SpikingGELU(gamma)``, SiLU -> ``SpikingSiLU(gamma)``."""
    return {
        nn.ReLU: lambda m: MSFNode(D=D),
        nn.GELU: lambda m: _spiking_gelu(m, gamma),
        nn.SiLU: lambda m: SpikingSiLU(gamma=gamma),
    }


def _spiking_gelu(module: nn.Module, gamma: float) -> SpikingGELU:
    # SpikingGELU is fitted to the erf GELU; the tanh approximation differs by up to ~5e-4
    # and would be calibrated against erf, so it is refused rather than swapped silently.
    approximate = getattr(module, "approximate", "none")
    if approximate != "none":
        raise ValueError(
            f"nn.GELU(approximate={approximate!r}) has no spiking counterpart: SpikingGELU "
            "approximates the erf GELU; use nn.GELU() or map this site explicitly in `mapping`"
        )
    return SpikingGELU(gamma=gamma)


def _lookup(name: str, module: nn.Module, mapping: Mapping[object, Factory | None]):
    for key, factory in mapping.items():  # name patterns first: they are the more specific
        if isinstance(key, str) and fnmatch.fnmatchcase(name, key):
            return True, factory
    for cls in type(module).__mro__:
        if cls in mapping:
            return True, mapping[cls]
    return False, None


def convert(
    model: nn.Module,
    mapping: Mapping[type | str, Factory | None] | None = None,
    *,
    D: int = 32,
    gamma: float = 0.1,
) -> nn.Module:
    """Return a deep copy of ``model`` with its activation modules replaced by spiking neurons.

    ``mapping`` is merged over :func:`default_mapping` (``D``, ``gamma``). Keys are module types
    (matched along the MRO) or qualified module names / ``fnmatch`` patterns (``"fpn.*"``), which
    take precedence over types; values are factories ``module -> new module`` or ``None`` to keep
    the ANN module. Only activations that are ``nn.Module`` instances can be replaced, one
    instance per site: a module instance registered at two sites raises ``ValueError``.
    ``model`` itself is not modified. The new neurons are uncalibrated: run
    ``neurons.calibrate`` (or set their bounds) before the forward pass.
    """
    if not isinstance(model, nn.Module):
        raise TypeError(f"model must be an nn.Module, got {type(model).__name__}")
    full: dict[object, Factory | None] = dict(default_mapping(D=D, gamma=gamma))
    if mapping is not None:
        for key, factory in mapping.items():
            if not (isinstance(key, str) or (isinstance(key, type) and issubclass(key, nn.Module))):
                raise TypeError(
                    f"mapping keys must be nn.Module subclasses or name patterns, got {key!r}"
                )
            if factory is not None and not callable(factory):
                raise TypeError(f"mapping[{key!r}] must be callable or None, got {factory!r}")
            full[key] = factory
    new = copy.deepcopy(model)
    sites: dict[int, str] = {}
    replacements: list[tuple[str, nn.Module]] = []
    for name, module in new.named_modules(remove_duplicate=False):
        matched, factory = _lookup(name, module, full)
        if not matched or factory is None or not name:
            continue
        if id(module) in sites:
            raise ValueError(
                f"the same {type(module).__name__} instance is used at sites "
                f"{sites[id(module)]!r} and {name!r}; give each activation site its own module"
            )
        sites[id(module)] = name
        try:
            replacement = factory(module)
        except ValueError as err:
            raise ValueError(f"site {name!r}: {err}") from None
        if not isinstance(replacement, nn.Module):
            raise TypeError(
                f"factory for site {name!r} returned {type(replacement).__name__}, not nn.Module"
            )
        replacements.append((name, replacement))
    for name, replacement in replacements:
        parent_name, _, attr = name.rpartition(".")
        parent = new.get_submodule(parent_name) if parent_name else new
        setattr(parent, attr, replacement)
    sj_functional.invalidate_reset_cache(new)
    return new
