"""Spike sites: where the spike-driven conversion puts a neuron in front of a linear operator.

The paper's module-specific conversion (``sites="paper"``) replaces the activation modules only,
so many linear operators of E-S2Feat keep reading dense values: LayerNorm outputs (``qkv``,
``fc1``), attention operands (q, k, v and the attention weights), the attention output
(``proj``), residual sums (the downsampling convs, the FPN's inputs), the MCTS (the stem) and the
gated products of the semantic branch. Each of those inputs passes through a :class:`SpikeSite`,
an identity in the ANN (no parameters, no cost, same checkpoints), which ``sites="all"`` turns
into a multi-level neuron: :class:`neurons.SignedMSFNode` where the values have both signs,
:class:`neurons.MSFNode` where they are never negative (the MCTS, softmax and sigmoid outputs).
The energy counter then bills the operator as synaptic operations like any other spike input.
"""

from __future__ import annotations

from torch import nn

__all__ = ["SITE_MODES", "SpikeSite", "spike_sites"]

#: ``convert_to_snn(sites=...)`` / ``--spiking``: the paper's activation sites, or those plus
#: every :class:`SpikeSite`.
SITE_MODES: tuple[str, ...] = ("paper", "all")


class SpikeSite(nn.Identity):
    """Identity marking the input of a linear operator that the ``"all"`` conversion makes spiking.

    Args:
        signed: whether the values here take both signs (a signed neuron is put here) or are
            never negative (an MSF neuron).
    """

    def __init__(self, signed: bool = True) -> None:
        super().__init__()
        self.signed = bool(signed)

    def extra_repr(self) -> str:
        return f"signed={self.signed}"


def spike_sites(model: nn.Module) -> list[tuple[str, SpikeSite]]:
    """``[(qualified name, site)]`` of the spike sites still identities in ``model``."""
    return [(n, m) for n, m in model.named_modules() if isinstance(m, SpikeSite)]
