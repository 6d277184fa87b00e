"""Common base class of the multi-level spiking neurons and the not-calibrated error."""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field

import torch
from spikingjelly.activation_based import neuron

from .kernels import _counts_served, serves_step
from .ops import compiled_path_enabled

__all__ = ["MultiLevelNode", "NotCalibratedError", "CalibrationRecord"]


class NotCalibratedError(ValueError):
    """A neuron whose bound (``x_max`` / ``y_max``) is not set was run outside calibration mode."""


@dataclass
class CalibrationRecord:
    """Per-batch statistics a neuron records in calibration mode (filled by ``neurons.calibrate``).

    ``maxima[i]`` is the largest ANN output of batch ``i``; ``percentiles[i]`` its
    ``percentile``-th percentile (all elements, zeros included) when ``percentile`` is set.
    """

    site: str
    percentile: float | None = None
    maxima: list[float] = field(default_factory=list)
    percentiles: list[float] = field(default_factory=list)
    #: Inputs kept for ``method="mse"``: up to ``keep_inputs`` values per batch, drawn evenly
    #: (a fixed stride, so calibration stays deterministic); 0 keeps none.
    keep_inputs: int = 0
    inputs: list[torch.Tensor] = field(default_factory=list)

    def record_input(self, x: torch.Tensor) -> None:
        if self.keep_inputs <= 0:
            return
        flat = x.detach().reshape(-1)
        stride = max(1, flat.numel() // self.keep_inputs)
        self.inputs.append(flat[::stride][: self.keep_inputs].clone())

    def record(self, y: torch.Tensor) -> None:
        y = y.detach()
        if not bool(torch.isfinite(y).all()):
            raise ValueError(
                f"calibration data at site {self.site!r} contains non-finite activations "
                f"(NaN or inf); check the calibration batches and the layers before this site"
            )
        flat = y.reshape(-1).float()
        if flat.numel() == 0:
            return
        self.maxima.append(float(flat.max()))
        if self.percentile is not None:
            k = max(1, min(flat.numel(), math.ceil(self.percentile / 100.0 * flat.numel())))
            self.percentiles.append(float(flat.kthvalue(k).values))


def tensor_version(t: torch.Tensor) -> int | None:
    """``t._version`` (bumped by every in-place op), or ``None`` for an inference tensor
    (made under ``torch.inference_mode``), which has no version counter: its in-place changes
    cannot be detected."""
    return None if t.is_inference() else t._version


class MultiLevelNode(neuron.BaseNode, metaclass=abc.ABCMeta):
    r"""Base of MSF / spiking GELU / spiking SiLU: a SpikingJelly ``BaseNode`` whose output is
    ``step * counts`` with integer spike counts in ``[count_min, count_max]``.

    Guarantees (the ``neurons`` contract):

    * ``last_counts``: the integer counts of the last forward call (output's shape and dtype), or
      ``None`` before the first call and after ``reset()`` (so ``functional.reset_net`` clears it).
      It is derived on first access from the kept output (``round(output / step)``, exact for the
      count ranges used), so the forward pass pays nothing for it; if the output was modified in
      place after the forward, reading it raises ``RuntimeError`` instead of returning wrong counts.
    * ``step``, ``count_min``, ``count_max``, ``signed``.
    * In calibration mode (``calibrating = True``) the node computes its ANN activation
      (``ann_activation``) and records the output statistics; otherwise a missing bound raises
      :class:`NotCalibratedError`.

    Subclasses implement ``ann_activation``, ``bound`` / ``_set_bound`` and the spiking forward.
    """

    bound_name: str = "bound"
    #: Whether the quantisation step follows the bound (MSF: ``x_max / D``); where it does
    #: not, a bound below the data's max only clips (``neurons.calibrate``'s ``"mse"``).
    bound_sets_step: bool = False

    def __init__(self, step_mode: str = "s", v_reset: float | None = 0.0) -> None:
        super().__init__(v_threshold=1.0, v_reset=v_reset, step_mode=step_mode)
        self.calibrating: bool = False
        self.calibration_record: CalibrationRecord | None = None
        self._last_output: torch.Tensor | None = None
        self._last_output_version: int | None = -1
        self._last_counts: torch.Tensor | None = None

    # --- contract -------------------------------------------------------------------------
    @property
    @abc.abstractmethod
    def step(self) -> float:
        """Quantisation step of the output (``output = step * counts``)."""

    @property
    @abc.abstractmethod
    def count_min(self) -> int:
        """Smallest spike count the neuron can emit."""

    @property
    @abc.abstractmethod
    def count_max(self) -> int:
        """Largest spike count the neuron can emit."""

    @property
    def signed(self) -> bool:
        """Whether counts can be negative (``count_min < 0``)."""
        return self.count_min < 0

    @property
    @abc.abstractmethod
    def bound(self) -> float | None:
        """The calibrated bound (``x_max`` or ``y_max``), ``None`` when not set."""

    def set_bound(self, value: float) -> None:
        """Set the calibrated bound (``x_max`` for MSF / SiLU, ``y_max`` for GELU)."""
        setattr(self, self.bound_name, value)

    @property
    def is_calibrated(self) -> bool:
        return self.bound is not None

    @abc.abstractmethod
    def ann_activation(self, x: torch.Tensor) -> torch.Tensor:
        """The ANN activation this neuron replaces (used in calibration mode)."""

    def calibration_values(self, y: torch.Tensor) -> torch.Tensor:
        """The values whose statistic sets the bound (the ANN output ``y`` itself by default)."""
        return y

    @property
    def last_counts(self) -> torch.Tensor | None:
        if self._last_counts is None and self._last_output is not None:
            out = self._last_output
            version = self._last_output_version  # None: kept by a compiled forward, unknown
            if version is not None and tensor_version(out) != version:
                raise RuntimeError(
                    f"{self._get_name()}: its last output was modified in place after the forward "
                    "pass, so its spike counts can no longer be recovered; avoid in-place ops "
                    "on neuron outputs (or read last_counts before them)"
                )
            step = self.step
            if serves_step(out, step):  # one fused pass, bit for bit the torch expression
                self._last_counts = _counts_served(out, step)
            else:
                self._last_counts = torch.round(out.detach() / step)
            self._last_output = None
        return self._last_counts

    # --- plumbing -------------------------------------------------------------------------
    def _keep_output(self, out: torch.Tensor) -> None:
        if torch.compiler.is_exporting():
            return  # a traced value: no counts to read later
        if out.dtype.itemsize < 4:
            self._check_counts_representable(out.dtype)
        # Written past nn.Module.__setattr__ (its checks for parameters, buffers, submodules
        # and SpikingJelly's memories took ~5 us per forward, every forward).
        self.__dict__.update(
            _last_output=out, _last_output_version=tensor_version(out), _last_counts=None
        )

    def _compiled_forward(self, x: torch.Tensor) -> torch.Tensor | None:
        """Under ``torch.compile``: the output by the neuron's custom operator
        (:mod:`neurons.ops`), kept for ``last_counts``, or ``None`` where the ordinary forward
        must be traced (calibration, multi-step, gradients, a state carried from a step before).
        """
        if not compiled_path_enabled(self, x):
            return None
        out = self._compiled_spike(x)
        if out is not None:
            # Plain attribute writes, which the compiler replays after the graph (the version
            # of a graph's output is unknown while tracing: None skips the in-place check).
            self._last_output = out
            self._last_output_version = None
            self._last_counts = None
        return out

    def _compiled_spike(self, x: torch.Tensor) -> torch.Tensor | None:
        """The spiking output by a custom operator, or ``None`` (no operator for this node)."""
        return None

    def _check_counts_representable(self, dtype: torch.dtype) -> None:
        """Refuse a 16-bit dtype in which ``step * k`` does not round back to ``k`` for every
        count, since ``last_counts`` (and every spike statistic built on it) would be wrong.

        E.g. bfloat16 keeps 8 significant bits: at step 0.1, counts 172 and 173 both become
        17.25. The result is cached per (dtype, step, range).
        """
        key = (dtype, self.step, self.count_min, self.count_max)
        if getattr(self, "_representable_key", None) == key:
            return
        k = torch.arange(self.count_min, self.count_max + 1, dtype=torch.float64)
        back = torch.round((k * self.step).to(dtype) / self.step).double()
        bad = k[back != k]
        if bad.numel():
            raise ValueError(
                f"{self._get_name()}: in {dtype} the outputs step*k cannot hold every spike count "
                f"k in [{self.count_min}, {self.count_max}] (step {self.step:.6g}; first "
                f"unrecoverable count {int(bad[0])}); run this neuron in float32, or lower its "
                f"bound ({self.bound_name})"
            )
        self._representable_key = key

    def reset(self) -> None:
        super().reset()
        self.__dict__.update(_last_output=None, _last_counts=None)  # as in _keep_output

    def materialize_states(self, inputs, states, step_mode):  # noqa: D102
        # Keep a fresh float state as a float: the single-step (T = 1) path then costs nothing.
        return states

    def _check_input(self, x: object) -> torch.Tensor:
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"{self._get_name()} expects a torch.Tensor, got {type(x).__name__}")
        if not x.is_floating_point():
            raise TypeError(
                f"{self._get_name()} expects a floating-point tensor, got dtype {x.dtype}"
            )
        return x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self._check_input(x)
        if self.calibrating:
            y = self.ann_activation(x)
            if self.calibration_record is not None:
                self.calibration_record.record(self.calibration_values(y))
                self.calibration_record.record_input(x)
            return y
        if self.bound is None:
            raise NotCalibratedError(
                f"{self._get_name()} has no {self.bound_name}: run neurons.calibrate(model, "
                f"batches) first or pass {self.bound_name}=... explicitly"
            )
        return super().forward(x)
