r"""The signed MSF neuron: a multi-level spike for a value of either sign (an identity site).

The paper's module-specific conversion replaces activation functions only, so in E-S2Feat every
linear operator after a LayerNorm, a residual sum, an attention product or a gating product still
reads dense values. ``neurofeat``'s spike-driven conversion (``sites="all"``) puts a neuron in
front of each of those operators; where the values have both signs it is this one.

Two MSF populations of ``D`` branches share the membrane, one for each sign (Fan et al.'s MSF
neuron mirrored, as the signed spiking GELU / SiLU of the paper emit negative counts):

.. math::
    n(u) = \mathrm{sign}(u)\,\mathrm{clip}\!\left(\left\lfloor |u|/\Delta + 1/2 \right\rfloor,
    0, D\right), \qquad \hat x = \Delta\, n(u), \qquad \Delta = x_{max}/D

so the counts lie in ``[-D, D]`` and ties round away from zero. The ANN function it replaces is
the identity, and calibration sets ``x_max`` from the largest ``|x|`` (``neurons.calibrate``).
Membrane dynamics, reset modes and the straight-through surrogate (over ``[-x_max, x_max]``)
are those of :class:`neurons.MSFNode`, applied to each population: ``n = n_D(u) - n_D(-u)``.
"""

from __future__ import annotations

import torch

from .functional import msf_counts
from .msf import MSFNode
from .surrogate import msf_spike

__all__ = ["SignedMSFNode"]


class SignedMSFNode(MSFNode):
    """Signed MSF neuron: counts in ``[-D, D]``, the spiking stand-in for an identity.

    Args: as :class:`neurons.MSFNode` (``x_max`` bounds ``|x|``).

    Shapes: ``[*] -> [*]``; output dtype = input dtype.
    """

    @property
    def count_min(self) -> int:
        return -self.D

    def ann_activation(self, x: torch.Tensor) -> torch.Tensor:
        return x

    def calibration_values(self, y: torch.Tensor) -> torch.Tensor:
        """The bound covers both signs: calibrate on ``|y|``."""
        return y.abs()

    def _reset_previous(self, u_prev: torch.Tensor) -> torch.Tensor:
        step = self.step
        if self.reset_mode == "hard":
            fired = msf_counts(u_prev.detach().abs(), step, self.D) > 0
            return u_prev.masked_fill(fired, 0.0)
        spikes = self._spike(u_prev)
        return u_prev - (spikes.detach() if self.detach_reset else spikes)

    def _spike(self, u: torch.Tensor) -> torch.Tensor:
        sg = self.surrogate_function
        return msf_spike(u, self.step, self.D, sg) - msf_spike(-u, self.step, self.D, sg)

    def single_step_functional_forward(self, inputs, states, **kwargs):  # noqa: D102
        u = self._charge(inputs[0], states[0])
        return (self._spike(u),), (u, *states[1:])

    def extra_repr(self) -> str:
        return (
            super().extra_repr().replace(f"counts=[0, {self.D}]", f"counts=[-{self.D}, {self.D}]")
        )
