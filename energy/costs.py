"""Energy cost per operation: CMOS presets with their sources, and user-defined costs.

The presets are the 45 nm figures of Horowitz, "Computing's energy problem (and what we can do
about it)", ISSCC 2014, doi:10.1109/ISSCC.2014.6757323 (Fig. 1.1.9), the table that SNN papers
use for theoretical energy. A MAC is billed as one multiply plus one add
(``E_MAC = E_mul + E_add``) and an accumulation (AC, the operation a spike triggers) as one add:

=========  ========  ========  =========  ======================================
preset     E_add/AC  E_mul     E_MAC      Horowitz 2014, 45 nm
=========  ========  ========  =========  ======================================
fp32       0.9 pJ    3.7 pJ    4.6 pJ     FAdd32 0.9, FMult32 3.7
fp16       0.4 pJ    1.1 pJ    1.5 pJ     FAdd16 0.4, FMult16 1.1
int32      0.1 pJ    3.1 pJ    3.2 pJ     Add32 0.1, Mult32 3.1
int8       0.03 pJ   0.2 pJ    0.23 pJ    Add8 0.03, Mult8 0.2
=========  ========  ========  =========  ======================================

SRAM access (same source): a 64-bit read costs 10 pJ from an 8 KB array, 20 pJ from 32 KB and
100 pJ from 1 MB; :func:`with_sram` adds that term (memory traffic is counted only when
``energy.profile(..., memory=True)``).

Two figures have no entry in Horowitz's table and are stated assumptions that callers can change:

- ``e_special_pj`` (exp, log, sqrt, rsqrt, sigmoid, tanh, erf, GELU, SiLU ... evaluated in
  software or by a small unit): billed as one MAC by default.
- ``e_neuron_pj`` (one membrane update of one neuron in one time step, ``u_t = λ·u_{t-1} + x_t``):
  billed as one accumulation by default; the threshold comparison is not billed separately.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import MappingProxyType

__all__ = [
    "Costs",
    "FP32_45NM",
    "FP16_45NM",
    "INT32_45NM",
    "INT8_45NM",
    "PRESETS",
    "SRAM_64BIT_READ_PJ",
    "get_costs",
    "with_sram",
]

HOROWITZ_2014 = (
    "M. Horowitz, 'Computing's energy problem (and what we can do about it)', ISSCC 2014, "
    "doi:10.1109/ISSCC.2014.6757323, 45 nm"
)


@dataclass(frozen=True)
class Costs:
    """Energy per operation in picojoules, used to turn operation counts into energy.

    Energy of a layer (see :mod:`energy.report`)::

        E = e_mac_pj·macs + e_ac_pj·(synops + adds) + e_mul_pj·muls + e_special_pj·specials
            + e_neuron_pj·neuron_updates + e_sram_pj·(memory bits / 64)

    Args:
        name: short label shown in every report (e.g. ``"fp32-45nm"``).
        e_mac_pj: one multiply-accumulate on dense values.
        e_ac_pj: one accumulation (addition); a synaptic operation costs one AC.
        e_mul_pj: one multiplication alone. ``None`` means ``e_mac_pj - e_ac_pj``.
        e_special_pj: one transcendental / special function evaluation. ``None`` means
            ``e_mac_pj`` (assumption, no Horowitz figure).
        e_neuron_pj: one neuron membrane update. ``None`` means ``e_ac_pj`` (assumption).
        bits: width of one dense value in memory, used for memory traffic.
        e_sram_pj: energy of one 64-bit memory access; 0 leaves memory traffic unbilled.
        source: where the figures come from.
    """

    name: str
    e_mac_pj: float
    e_ac_pj: float
    e_mul_pj: float | None = None
    e_special_pj: float | None = None
    e_neuron_pj: float | None = None
    bits: int = 32
    e_sram_pj: float = 0.0
    source: str = field(default="user-defined", compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Costs.name must be a non-empty string, got {self.name!r}")
        for attr in ("e_mac_pj", "e_ac_pj", "e_mul_pj", "e_special_pj", "e_neuron_pj", "e_sram_pj"):
            value = getattr(self, attr)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError(f"Costs.{attr} must be a number in pJ, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"Costs.{attr} must be finite and >= 0 pJ, got {value!r}")
        if isinstance(self.bits, bool) or not isinstance(self.bits, int) or self.bits <= 0:
            raise ValueError(f"Costs.bits must be a positive integer, got {self.bits!r}")
        # Resolve the derived defaults once, so the frozen object carries plain numbers.
        if self.e_mul_pj is None:
            object.__setattr__(self, "e_mul_pj", max(self.e_mac_pj - self.e_ac_pj, 0.0))
        if self.e_special_pj is None:
            object.__setattr__(self, "e_special_pj", float(self.e_mac_pj))
        if self.e_neuron_pj is None:
            object.__setattr__(self, "e_neuron_pj", float(self.e_ac_pj))

    def to_dict(self) -> dict[str, object]:
        """All fields as a JSON-ready dict."""
        return {
            "name": self.name,
            "e_mac_pj": self.e_mac_pj,
            "e_ac_pj": self.e_ac_pj,
            "e_mul_pj": self.e_mul_pj,
            "e_special_pj": self.e_special_pj,
            "e_neuron_pj": self.e_neuron_pj,
            "bits": self.bits,
            "e_sram_pj": self.e_sram_pj,
            "source": self.source,
        }

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> Costs:
        """Inverse of :meth:`to_dict` (unknown keys are an error)."""
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"Costs: unknown field(s) {sorted(unknown)}; expected {sorted(known)}")
        return cls(**data)  # type: ignore[arg-type]


FP32_45NM = Costs("fp32-45nm", 4.6, 0.9, e_mul_pj=3.7, bits=32, source=HOROWITZ_2014)
FP16_45NM = Costs("fp16-45nm", 1.5, 0.4, e_mul_pj=1.1, bits=16, source=HOROWITZ_2014)
INT32_45NM = Costs("int32-45nm", 3.2, 0.1, e_mul_pj=3.1, bits=32, source=HOROWITZ_2014)
INT8_45NM = Costs("int8-45nm", 0.23, 0.03, e_mul_pj=0.2, bits=8, source=HOROWITZ_2014)

PRESETS: MappingProxyType[str, Costs] = MappingProxyType(
    {c.name: c for c in (FP32_45NM, FP16_45NM, INT32_45NM, INT8_45NM)}
    | {"fp32": FP32_45NM, "fp16": FP16_45NM, "int32": INT32_45NM, "int8": INT8_45NM}
)
"""Presets by name (``"fp32-45nm"`` or the short ``"fp32"``)."""

SRAM_64BIT_READ_PJ: MappingProxyType[str, float] = MappingProxyType(
    {"8KB": 10.0, "32KB": 20.0, "1MB": 100.0}
)
"""Energy of one 64-bit SRAM read by array size (Horowitz 2014, 45 nm)."""


def with_sram(costs: Costs, size: str | float = "32KB") -> Costs:
    """Return ``costs`` with a memory-access term.

    Args:
        costs: the arithmetic costs.
        size: ``"8KB"``, ``"32KB"`` or ``"1MB"`` (Horowitz 2014 64-bit read: 10 / 20 / 100 pJ),
            or an energy per 64-bit access in pJ.
    """
    if not isinstance(costs, Costs):
        raise TypeError(f"with_sram(costs=...) expects a Costs, got {type(costs).__name__}")
    if isinstance(size, str):
        key = size.upper().replace(" ", "")
        if key not in SRAM_64BIT_READ_PJ:
            raise ValueError(
                f"with_sram(size={size!r}): expected one of {list(SRAM_64BIT_READ_PJ)} or pJ"
            )
        e_sram = SRAM_64BIT_READ_PJ[key]
        label = f"{costs.name}+sram{key}"
        source = f"{costs.source}; SRAM {key} 64-bit read {e_sram} pJ ({HOROWITZ_2014})"
    else:
        e_sram = float(size)
        label = f"{costs.name}+sram{e_sram:g}pJ"
        source = f"{costs.source}; memory access {e_sram} pJ per 64 bits (user-defined)"
    return replace(costs, name=label, e_sram_pj=e_sram, source=source)


def get_costs(costs: Costs | str) -> Costs:
    """Resolve a :class:`Costs` or a preset name (see :data:`PRESETS`)."""
    if isinstance(costs, Costs):
        return costs
    if isinstance(costs, str):
        if costs in PRESETS:
            return PRESETS[costs]
        raise ValueError(f"costs={costs!r} is not a preset; expected one of {sorted(PRESETS)}")
    raise TypeError(f"costs must be a Costs or a preset name, got {type(costs).__name__}")
