"""Operator-level energy accounting for ANNs and (multi-level, signed) SNNs.

``energy.profile(model, x)`` counts MACs (dense inputs) and synaptic operations (spike inputs,
known by their origin at SpikingJelly / ``neurons`` neurons), neuron updates, normalisation,
softmax, elementwise operations and optionally memory traffic, per module, and bills them with
CMOS cost presets (Horowitz 2014, 45 nm). See :mod:`energy.counting` for the exact rules.
"""

from .costs import (
    FP16_45NM,
    FP32_45NM,
    INT8_45NM,
    INT32_45NM,
    PRESETS,
    SRAM_64BIT_READ_PJ,
    Costs,
    get_costs,
    with_sram,
)
from .counting import CONVENTIONS, SPIKE_DETECTION, OpCounter
from .many import ManyReport, profile_many
from .neurobench import NEURON_TYPES, neurobench_model
from .plots import plot_energy, plot_firing_rates, save_figure
from .profiling import EnergyWarning, profile
from .readings import READINGS, RECIPE_CITATIONS, RECIPES
from .reconcile import Comparison, compare, reconcile
from .report import EnergyReport, markdown_table
from .rules import (
    CATEGORIES,
    COMPUTE_CATEGORIES,
    Counts,
    LinearCall,
    Operand,
    declared_ops,
    register_rule,
    unregister_rule,
)
from .sources import (
    SpikeSource,
    register_spike_source,
    registered_spike_sources,
    unregister_spike_source,
)
from .spikes import SpikeInfo

__all__ = [
    "ManyReport",
    "profile_many",
    "NEURON_TYPES",
    "neurobench_model",
    "CATEGORIES",
    "COMPUTE_CATEGORIES",
    "CONVENTIONS",
    "Comparison",
    "Costs",
    "Counts",
    "LinearCall",
    "Operand",
    "EnergyReport",
    "EnergyWarning",
    "FP16_45NM",
    "FP32_45NM",
    "INT32_45NM",
    "INT8_45NM",
    "OpCounter",
    "PRESETS",
    "READINGS",
    "RECIPES",
    "RECIPE_CITATIONS",
    "SPIKE_DETECTION",
    "SRAM_64BIT_READ_PJ",
    "SpikeInfo",
    "SpikeSource",
    "compare",
    "declared_ops",
    "get_costs",
    "plot_energy",
    "plot_firing_rates",
    "profile",
    "reconcile",
    "register_rule",
    "register_spike_source",
    "registered_spike_sources",
    "markdown_table",
    "save_figure",
    "unregister_rule",
    "unregister_spike_source",
    "with_sram",
]
