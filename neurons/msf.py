r"""The multi-synaptic firing (MSF) neuron, the spiking replacement of ReLU (paper Sec. III-B-1)."""

from __future__ import annotations

import torch
from spikingjelly.activation_based import surrogate as sj_surrogate

from .base import MultiLevelNode, tensor_version
from .functional import check_num_levels, check_positive, msf_counts
from .surrogate import msf_spike

__all__ = ["MSFNode"]

_RESET_MODES = ("hard", "soft")


class MSFNode(MultiLevelNode):
    r"""MSF neuron: D synaptic branches with thresholds :math:`V_{th}^d = (d - 1/2)\Delta`.

    Single step (one call = one time step), Eq. (1)-(2) of the paper:

    .. math::
        n_D(u) = \mathrm{clip}\left(\left\lfloor u/\Delta + 1/2 \right\rfloor, 0, D\right),
        \qquad \hat x = \Delta\, n_D(u), \qquad \Delta = x_{max} / D

    Membrane dynamics over time steps (Fan et al. 2025), ``u_0 = x_0``:

    .. math::
        \text{hard:}\quad u_t = \lambda\, u_{t-1} (1 - \mathbb{1}[n_{t-1} > 0]) + x_t
        \qquad
        \text{soft:}\quad u_t = \lambda\, (u_{t-1} - \Delta n_{t-1}) + x_t

    with leak :math:`\lambda = 0.25` (``leak``). The hard-reset mask never carries gradient; in
    soft mode the subtracted :math:`\Delta n_{t-1}` is detached when ``detach_reset`` is True.
    ``D = 1`` with hard reset is exactly a LIF neuron (:math:`\tau = 4/3`, no input decay,
    threshold :math:`\Delta/2`) whose spikes are scaled by :math:`\Delta`; soft reset with any D
    is SpikingJelly's ``ILIFNode`` (threshold :math:`\Delta`) except at exact ties, where ILIF
    rounds half to even and MSF rounds half up.

    The memory ``v`` holds :math:`u_t`, the membrane potential *before* the reset, as written in
    the recurrence above; the reset is applied when the next step charges. A single-step call on
    a fresh neuron (``reset()`` state) therefore costs only Eq. (1)-(2). Like every SpikingJelly
    node, state persists across calls in single-step mode until ``functional.reset_net``; call it
    between independent inputs. A state of another shape than the input is treated as fresh.

    Args:
        D: number of branches (integer >= 1); the count range is ``[0, D]``.
        x_max: calibrated bound (> 0), or ``None`` until ``neurons.calibrate`` sets it.
        step_mode: ``"s"`` (input ``[B, ...]``) or ``"m"`` (input ``[T, B, ...]``).
        reset_mode: ``"hard"`` (original MSF) or ``"soft"`` (subtract ``n * step``).
        leak: the membrane leak :math:`\lambda` in ``[0, 1]``.
        surrogate_function: ``None`` for the per-threshold rectangular windows (straight-through
            over ``[0, x_max]``), or a SpikingJelly surrogate used as the window shape.
        detach_reset: detach the soft-reset term (the hard-reset mask is always detached).

    Shapes: ``[*] -> [*]``; output dtype = input dtype (float16/bfloat16/float32/float64).
    """

    bound_name = "x_max"
    bound_sets_step = True

    def __init__(
        self,
        D: int = 32,
        x_max: float | None = None,
        step_mode: str = "s",
        reset_mode: str = "hard",
        leak: float = 0.25,
        surrogate_function: sj_surrogate.SurrogateFunctionBase | None = None,
        detach_reset: bool = True,
    ) -> None:
        super().__init__(step_mode=step_mode)
        self.D = check_num_levels("D", D)
        if reset_mode not in _RESET_MODES:
            raise ValueError(f"reset_mode must be one of {_RESET_MODES}, got {reset_mode!r}")
        if isinstance(leak, bool) or not isinstance(leak, (int, float)) or not 0.0 <= leak <= 1.0:
            raise ValueError(f"leak must be a number in [0, 1], got {leak!r}")
        if surrogate_function is not None and not isinstance(
            surrogate_function, sj_surrogate.SurrogateFunctionBase
        ):
            raise TypeError(
                "surrogate_function must be None or a spikingjelly SurrogateFunctionBase, got "
                f"{type(surrogate_function).__name__}"
            )
        self.reset_mode = reset_mode
        self.leak = float(leak)
        self.surrogate_function = surrogate_function
        self.detach_reset = bool(detach_reset)
        self._x_max: float | None = None
        self._v_version = -1
        if x_max is not None:
            self.x_max = x_max

    # --- bounds ---------------------------------------------------------------------------
    @property
    def x_max(self) -> float | None:
        """Calibrated upper bound of the input; ``step = x_max / D``."""
        return self._x_max

    @x_max.setter
    def x_max(self, value: float) -> None:
        self._x_max = check_positive("x_max", value)

    @property
    def bound(self) -> float | None:
        return self._x_max

    @property
    def step(self) -> float:
        r""":math:`\Delta = x_{max}/D`."""
        if self._x_max is None:
            raise AttributeError("MSFNode.step is undefined until x_max is set (calibrate first)")
        return self._x_max / self.D

    @property
    def count_min(self) -> int:
        return 0

    @property
    def count_max(self) -> int:
        return self.D

    def ann_activation(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(x)

    # --- dynamics -------------------------------------------------------------------------
    def _reset_previous(self, u_prev: torch.Tensor) -> torch.Tensor:
        step = self.step
        if self.reset_mode == "hard":
            fired = msf_counts(u_prev.detach(), step, self.D) > 0
            return u_prev.masked_fill(fired, 0.0)
        spikes = msf_spike(u_prev, step, self.D, self.surrogate_function)
        return u_prev - (spikes.detach() if self.detach_reset else spikes)

    def _charge(self, x: torch.Tensor, v: object) -> torch.Tensor:
        if not isinstance(v, torch.Tensor):
            return x if v == 0.0 else x + self.leak * float(v)
        if v.shape != x.shape:
            return x
        return self.leak * self._reset_previous(v.to(x.dtype)) + x

    def single_step_functional_forward(self, inputs, states, **kwargs):  # noqa: D102
        x = inputs[0]
        u = self._charge(x, states[0])
        out = msf_spike(u, self.step, self.D, self.surrogate_function)
        return (out,), (u, *states[1:])

    def multi_step_functional_forward(self, inputs, states, **kwargs):  # noqa: D102
        x_seq = inputs[0]
        v = states[0]
        outs = []
        for t in range(x_seq.shape[0]):
            (out,), (v, *_) = self.single_step_functional_forward((x_seq[t],), (v,))
            outs.append(out)
        return (torch.stack(outs),), (v, *states[1:])

    def _compiled_spike(self, x: torch.Tensor) -> torch.Tensor | None:
        v = self._memories["v"]
        if isinstance(v, torch.Tensor) or v != 0.0:
            return None  # only a fresh state charges to u = x; see _charge
        out = torch.ops.neurons.msf_spike(x, self.step, self.D, self.signed)
        self._memories["v"] = x
        self._v_version = None  # unknown while tracing: the next eager step skips its check
        return out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.compiler.is_compiling():
            out = self._compiled_forward(x)
            if out is not None:
                return out
        v = self._memories["v"]
        if (
            isinstance(v, torch.Tensor)
            and self._v_version is not None
            and (tensor_version(v) != self._v_version)
        ):
            raise RuntimeError(
                "MSFNode: its membrane state was modified in place since the last step (the "
                "first step keeps a reference to its input); do not modify inputs in place "
                "between steps, or call functional.reset_net first"
            )
        out = super().forward(x)
        if not self.calibrating:
            self._keep_output(out)
            v = self._memories["v"]
            self._v_version = tensor_version(v) if isinstance(v, torch.Tensor) else -1
        return out

    def detach(self) -> None:
        # Out of place: the state of the first step may be the caller's input tensor.
        v = self._memories["v"]
        if isinstance(v, torch.Tensor):
            self._memories["v"] = v.detach()
            self._v_version = tensor_version(self._memories["v"])
        self.v_seq = self.v_seq.detach() if isinstance(self.v_seq, torch.Tensor) else self.v_seq

    def reset(self) -> None:
        super().reset()
        self._v_version = -1

    def extra_repr(self) -> str:
        step = "None" if self._x_max is None else f"{self.step:.6g}"
        x_max = "None" if self._x_max is None else f"{self._x_max:.6g}"
        return (
            f"D={self.D}, x_max={x_max}, step={step}, counts=[0, {self.D}], "
            f"reset_mode={self.reset_mode}, leak={self.leak}, step_mode={self.step_mode}"
        )
