"""Recipes and readings: how the counts of a pass become energy, by this library's rules, the
literature's recipes, and the two tools the field uses most.

Every row's counts are in the report whatever the recipe; a recipe decides what the **linear**
rows cost (and which categories are billed by default):

- ``operator`` (default): this library's exact rules, every category: ``e_mac·macs +
  e_ac·(synops + shift_adds + bias_adds + adds) + e_mul·muls + e_special·specials +
  e_neuron·neuron_updates``.
- ``rate`` (Kim et al. 2020; Spikformer, SpikeYOLO): ``E_MAC·FLOPs_dense + E_AC·Σ_l fr_l·FLOPs_l``
  with ``fr_l`` the mean spike count of layer l's input (``rate_acs``).
- ``all-ac``: every linear operator after the encoding (first) layer is one accumulation per
  MAC, whatever its inputs (the E-S2Feat paper's 2.52 mJ); an ANN costs its dense MACs.

The **readings** (``profile(..., readings=True)``, on by default for these two recipes) say what
another tool would report for the same pass, counted by value as that tool does:

- ``neurobench``: NeuroBench 2.3's ``SynapticOperations`` on ``TorchModel``: only the inputs of
  ``nn.Linear`` / ``nn.Conv1d/2d/3d`` modules count (functional matmuls and attention do not);
  an input whose values all lie in ``{-1, 0, 1}`` is "spiking" and its nonzero elements times
  their fan-out are ``Effective_ACs`` (``nb_acs``), any other input's nonzero elements times
  fan-out are ``Effective_MACs`` (``nb_macs``); biases are not counted. A multi-level spike of
  value ``step·n`` is not in that set, so it is billed as MACs. Energy ``E_MAC·nb_macs +
  E_AC·nb_acs``. ``ActivationSparsity`` (zero outputs over all outputs of the activation
  layers: the spike sources, ``nn.ReLU``, ``nn.Sigmoid``) is :meth:`EnergyReport.neurobench`.
- ``spikingjelly``: SpikingJelly 2.0's ``op_counter`` ``MACCounter`` + ``SynOpCounter`` on
  ``mm``, ``addmm``, ``bmm``, ``baddbmm`` and ``convolution``: an operand whose values are all
  0 or 1 (or bool) is a spike tensor and costs its nonzero elements times their fan-out as
  SynOps (``sj_acs``); otherwise every MAC is billed (``sj_macs``), zeros included. Multi-level
  counts, and binary spikes scaled by a step other than 1, are therefore dense MACs; fused
  attention, LSTM kernels and ``mv`` are not counted. Energy ``E_MAC·sj_macs + E_AC·sj_acs``
  (``estimate_simple_energy`` adds its ACCounter's elementwise additions and its memory model
  on top).

Both bill the ``linear`` category only by default.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "READINGS",
    "RECIPES",
    "RECIPE_CITATIONS",
    "RECIPE_INCLUDE",
    "recipe_ops",
    "resolve_recipe",
]

#: How linear operators are billed: this library's operator rules, or the literature's recipes.
RECIPES = ("operator", "rate", "all-ac")
#: Other tools' readings of the same pass (they need ``profile(..., readings=True)``).
READINGS = ("neurobench", "spikingjelly")
#: Categories a recipe bills when ``include`` is not given (None: every counted category).
RECIPE_INCLUDE: dict[str, tuple[str, ...] | None] = {
    "operator": None,
    "rate": ("linear",),
    "all-ac": ("linear",),
    "neurobench": ("linear",),
    "spikingjelly": ("linear",),
}
#: Where each recipe and reading comes from.
RECIPE_CITATIONS: dict[str, str] = {
    "operator": "this library's operator-level rules (energy.counting): MACs of dense operands, "
    "exact synaptic operations of spike operands, and every other operator",
    "rate": "S. Kim, S. Park, B. Na, S. Yoon, 'Spiking-YOLO: Spiking neural network for "
    "energy-efficient object detection', AAAI 2020 (the E-S2Feat paper's reference); "
    "Z. Zhou et al., 'Spikformer', ICLR 2023; X. Luo et al., 'Integer-valued training and "
    "spike-driven inference spiking neural network (SpikeYOLO)', ECCV 2024",
    "all-ac": "the reading of the operation-count method under which every operation after "
    "the encoding layer is an accumulation (the E-S2Feat paper's 2.52 mJ)",
    "neurobench": "NeuroBench 2.3.0, neurobench.metrics.workload.SynapticOperations "
    "(Effective_MACs, Effective_ACs) and ActivationSparsity; J. Yik et al., 'The neurobench "
    "framework for benchmarking neuromorphic computing algorithms and systems', Nature "
    "Communications 2025",
    "spikingjelly": "SpikingJelly 2.0.0, spikingjelly.activation_based.op_counter MACCounter "
    "and SynOpCounter (binary spike test by value)",
}
RECIPE_TEXT = {
    "rate": "E_MAC x MACs of dense operands + E_AC x sum_l fr_l x FLOPs_l of spike operands",
    "all-ac": "E_MAC x MACs of the encoding (first) layer + E_AC x every later MAC",
    "neurobench": "E_MAC x NeuroBench's Effective_MACs + E_AC x its Effective_ACs (inputs of "
    "Linear/Conv modules; spikes = values in {-1, 0, 1})",
    "spikingjelly": "E_MAC x SpikingJelly's MACCounter + E_AC x its SynOpCounter (mm/bmm/conv; "
    "spikes = values in {0, 1})",
}


def resolve_recipe(recipe: str) -> str:
    """Validate a recipe or reading name (ValueError naming the value and the choices)."""
    if recipe not in RECIPES + READINGS:
        raise ValueError(f"recipe={recipe!r}: unknown recipe; expected one of {RECIPES + READINGS}")
    return recipe


def recipe_ops(
    col: dict[str, np.ndarray], recipe: str, spiking: bool
) -> tuple[np.ndarray, np.ndarray] | None:
    """Per row, the operations a recipe bills at E_MAC and at E_AC if the row is a linear one
    (None for the ``operator`` recipe, whose rules bill every column)."""
    if recipe == "rate":
        return col["macs"], col["rate_acs"]
    if recipe == "all-ac":
        if not spiking:
            return col["macs"], np.zeros_like(col["macs"])
        after = col["macs"] + col["spike_macs"] - col["encoding_macs"]
        return col["encoding_macs"], after
    if recipe == "neurobench":
        return col["nb_macs"], col["nb_acs"]
    if recipe == "spikingjelly":
        return col["sj_macs"], col["sj_acs"]
    return None
