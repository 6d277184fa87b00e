"""Operator-level counting of MACs, synaptic operations and the other categories.

:class:`OpCounter` is a :class:`~torch.utils._python_dispatch.TorchDispatchMode`: every aten
operator of the forward pass goes through it, so ``torch.matmul``, ``@``, ``F.linear``,
``F.conv2d``, ``einsum`` and ``F.scaled_dot_product_attention`` are all seen, not only
``nn.Conv2d`` / ``nn.Linear`` modules. Forward pre/post hooks on the model's modules keep a stack
of qualified names (the technique of ``torch.utils.flop_counter.FlopCounterMode``), and each
operator is attributed to the innermost module running it (``"(root)"`` outside any child).

Linear operators (count per call)
---------------------------------
Dense input: MACs as in ``FlopCounterMode`` (its FLOPs / 2), padding positions included:

- conv (any dims, stride, padding, dilation, groups): ``N·C_out·ΠH_out·(C_in/G)·ΠK``;
  transposed conv: ``N·ΠH_in·C_in·(C_out/G)·ΠK``.
- ``mm``/``addmm`` ``[M,K]@[K,N]``: ``M·K·N``; ``bmm``/``baddbmm``: ``B·M·K·N``; ``linear`` on
  ``[..., K]``: ``(numel/K)·K·N``; fused attention: ``B·H·S_q·S_k·(D + D_v)`` (QK^T and AV).

Spike input (a tensor marked by :mod:`energy.spikes`): synaptic operations, exactly
``Σ_i c(n_i)·fanout_i`` where ``fanout_i`` is the number of outputs input element ``i`` reaches
and ``c`` is the convention's per-element cost:

- ``count``: ``c(n) = |n|`` (a spike of value k costs |k| accumulations, SpikeYOLO).
- ``bitplane``: ``c(n) = popcount(|n|)``, plus ``P_+ + P_- - 1`` plane-combining additions per
  output element (``shift_adds``), exactly the evaluation of ``neurons.bitplane.bitplane_linear``:
  ``W(Δn) = Δ·Σ_b 2^b·(W·β_b(n^+) − W·β_b(n^-))`` with ``n^± = max(±n, 0)`` split into
  ``P_± = bit_length(max n^±)`` binary planes (over the tensor entering the layer; a part with
  no spike has no plane). Each plane ``W·β`` is additions only (``popcount`` accumulations per
  input element times its fan-out); the factors ``±2^b`` are shifts, and summing the
  ``P_+ + P_-`` plane results costs one addition each after the first. Binary spikes (one plane)
  cost the same under both conventions.

The fan-out of a conv input element is ``(C_out/G)·Π_d f_d(i_d)`` with the 1-D fan-out
``f_d(i) = #{(o, k): o·s + k·dil − p = i, 0 ≤ o < H_out, 0 ≤ k < K}`` (transposed:
``#{k: 0 ≤ i·s + k·dil − p < H_out}``), so padding, stride and dilation are exact; the layer's
synops are ``(C_out/G)·Σ_pos (Σ_{n,c} c(x))[pos]·F[pos]``.

How it is evaluated (all integer arithmetic, exact): each neuron output's histogram of counts
is taken once (one ``bincount``, it also gives the firing statistics) and follows the operators
that move every element a known number of times (:mod:`energy.spikes`). Where the consumer's
input has a histogram, ``Σ c(n)`` and ``P_±`` are read from it: a Linear / matmul operand and a
conv with a constant fan-out (1x1) cost no pass over the tensor, and a 2-D conv whose fan-out is
constant but for a few border rows and columns (stride 1) reads only those
(``F = (m_h − δ_h) ⊗ (m_w − δ_w)``, expanded). Otherwise one pass computes the per-element
costs in 1- or 4-byte integers.
Matmul ``[M,K]@[K,N]``: spike left operand ``Σ c(a)·N``, spike right operand ``Σ c(b)·M``; when
both are spikes the cheaper side is billed. Biases cost one addition per output element (per
token for ``[B, N, C]`` inputs), in ``bias_adds``.

Other categories
----------------
- ``neuron``: one update per neuron element per call (``numel`` of a ``BaseNode`` output, so
  ``T·B·…`` in multi-step mode); operators inside a neuron module are not counted elsewhere.
- ``norm``: inference BatchNorm is a folded affine, 1 MAC per element; LayerNorm, GroupNorm and
  training BatchNorm: per element 2 adds (sum, x−μ), 2 MACs ((x−μ)², affine), 1 mul (·rstd),
  plus 1 special (rsqrt) per normalised group.
- ``softmax``: per element 3 adds (max, x−max, sum), 1 special (exp), 1 mul (normalise); fused
  attention adds 1 mul per score for the scale (and 1 add for a mask).
- ``elementwise``: one operation per output element whatever the inputs: add-class (add, sub,
  neg, abs, compare/select: relu, clamp, max, min, where, rounding), mul-class (mul, div), MAC
  (addcmul, addcdiv, lerp), special (exp, log, sqrt, rsqrt, sigmoid, tanh, erf, GELU, SiLU, pow
  ...); reductions per input element (sum/max: 1 add; mean: 1 add + 1 mul per output; vector
  norm: 1 MAC + 1 sqrt per output); pooling (avg: ΠK adds + 1 mul per output, max: ΠK − 1
  compares); bilinear upsampling 3 MACs + 3 adds per output. Data movement (views, copies,
  cat, pad, nearest upsampling, pixel shuffle, indexing) is free.
- ``memory`` (only with ``memory=True``): for each counted operator, the weights read (values),
  the dense activations read and written (values) and spike activations (``storage_bits`` per
  element, ``ceil(log2(levels))``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn
from torch.nn.modules.module import (
    register_module_forward_hook,
    register_module_forward_pre_hook,
)
from torch.utils._python_dispatch import (
    TorchDispatchMode,
    _get_current_dispatch_mode,
    _pop_mode,
    _push_mode,
)
from torch.utils.weak import WeakIdKeyDictionary

from neurons.kernels import spike_cost_map

from .sources import SpikeSource, _register_foreign, find_spike_source
from .spikes import (
    SpikeInfo,
    align_histogram,
    element_costs,
    grid_histogram,
    level_tables,
    popcount_table,
    propagate,
    rescaled,
    scalar_value,
    spike_preserving_ops,
)

__all__ = [
    "CATEGORIES",
    "COMPUTE_CATEGORIES",
    "CONVENTIONS",
    "COUNT_COLUMNS",
    "OpCounter",
    "conv_fanout_1d",
    "conv_macs",
]

aten = torch.ops.aten

CONVENTIONS = ("bitplane", "count")
COMPUTE_CATEGORIES = ("linear", "neuron", "norm", "softmax", "elementwise")
CATEGORIES = (*COMPUTE_CATEGORIES, "memory")
COUNT_COLUMNS = (
    "calls",
    "macs",
    "synops",
    "shift_adds",
    "bias_adds",
    "adds",
    "muls",
    "specials",
    "neuron_updates",
    "weight_values",
    "act_values",
    "spike_bits",
    "spike_macs",
    "encoding_macs",
)
#: Float columns of the literature's recipes (see :mod:`energy.report`).
RECIPE_FLOAT_COLUMNS = ("rate_acs",)
#: Rules for the model inputs: which of them are spike tensors (see ``energy.profile``).
SPIKE_INPUT_RULES = ("binary", "integer")
ROOT = "(root)"

# (macs, adds, muls, specials) per output element.
_ADD = (0, 1, 0, 0)
_MUL = (0, 0, 1, 0)
_MAC = (1, 0, 0, 0)
_SPECIAL = (0, 0, 0, 1)
_ZERO = (0, 0, 0, 0)
_ELEMENTWISE_PER_OUTPUT: dict[str, tuple[int, int, int, int]] = {
    **dict.fromkeys(
        "add sub rsub neg abs relu clamp clamp_min clamp_max maximum minimum fmax fmin where "
        "gt ge lt le eq ne sign sgn floor ceil round trunc frac hardtanh threshold masked_fill "
        "logical_not logical_and logical_or logical_xor bitwise_not bitwise_and bitwise_or "
        "bitwise_xor isnan isinf isfinite nan_to_num heaviside copysign relu6".split(),
        _ADD,
    ),
    **dict.fromkeys(
        "mul div square leaky_relu _prelu_kernel floor_divide remainder fmod xlogy".split(), _MUL
    ),
    **dict.fromkeys("addcmul addcdiv".split(), _MAC),
    "lerp": (1, 1, 0, 0),
    **dict.fromkeys(
        "exp exp2 expm1 log log2 log10 log1p sqrt rsqrt reciprocal sigmoid tanh erf erfc gelu "
        "silu mish softplus elu selu celu hardswish hardsigmoid pow sin cos tan atan atan2 asin "
        "acos sinh cosh asinh acosh atanh erfinv logit log_sigmoid_forward glu".split(),
        _SPECIAL,
    ),
    "upsample_linear1d": (1, 1, 0, 0),
    "upsample_bilinear2d": (3, 3, 0, 0),
    "_upsample_bilinear2d_aa": (3, 3, 0, 0),
    "upsample_trilinear3d": (7, 7, 0, 0),
    "upsample_bicubic2d": (20, 0, 0, 0),
}
# ((per input element), (per output element)) for reductions.
_REDUCTIONS: dict[str, tuple[tuple[int, int, int, int], tuple[int, int, int, int]]] = {
    **dict.fromkeys(
        "sum amax amin aminmax max min cumsum logsumexp argmax argmin any all "
        "count_nonzero".split(),
        (_ADD, _ZERO),
    ),
    "mean": (_ADD, _MUL),
    "prod": (_MUL, _ZERO),
    "linalg_vector_norm": (_MAC, _SPECIAL),
    "norm": (_MAC, _SPECIAL),
    "var": ((1, 2, 0, 0), _MUL),
    "var_mean": ((1, 2, 0, 0), _MUL),
    "std": ((1, 2, 0, 0), (0, 0, 1, 1)),
    "std_mean": ((1, 2, 0, 0), (0, 0, 1, 1)),
    "_adaptive_avg_pool2d": (_ADD, _MUL),
    "_adaptive_avg_pool3d": (_ADD, _MUL),
    "adaptive_max_pool1d": (_ADD, _ZERO),
    "adaptive_max_pool2d": (_ADD, _ZERO),
    "adaptive_max_pool3d": (_ADD, _ZERO),
}
_SOFTMAX = {"_softmax", "_log_softmax", "_safe_softmax"}
_NORMS = {
    "native_batch_norm",
    "_native_batch_norm_legit",
    "_native_batch_norm_legit_no_training",
    "native_layer_norm",
    "native_group_norm",
}
_FUSED_ATTENTION = {
    "_scaled_dot_product_flash_attention_for_cpu",
    "_scaled_dot_product_flash_attention",
    "_scaled_dot_product_efficient_attention",
    "_scaled_dot_product_cudnn_attention",
}
_MAX_POOL = {"max_pool1d", "max_pool2d", "max_pool3d", "max_pool2d_with_indices"}
_MAX_POOL |= {"max_pool3d_with_indices"}
_AVG_POOL = {"avg_pool1d", "avg_pool2d", "avg_pool3d"}
_ANY_OPERAND = frozenset((aten.where, aten.mul))
_ACCUMULATING = frozenset(
    ("index_add", "scatter_add", "scatter_reduce", "index_put", "_index_put_impl", "scatter")
)
#: Operators that cost nothing: data movement, views, copies, indexing, factories, random
#: numbers, metadata and assertions. Any other operator without a rule is reported in
#: ``unknown_ops``, never silently dropped.
_FREE = frozenset(
    (
        "view _unsafe_view reshape _reshape_alias permute transpose t expand expand_as squeeze "
        "unsqueeze flatten unflatten slice select narrow split split_with_sizes unbind chunk "
        "unsafe_split unsafe_split_with_sizes unsafe_chunk "
        "tensor_split clone contiguous _to_copy to _copy_from _copy_from_and_resize copy detach "
        "alias as_strided lift lift_fresh lift_fresh_copy cat stack hstack vstack "
        "upsample_nearest1d upsample_nearest2d upsample_nearest3d _upsample_nearest_exact1d "
        "_upsample_nearest_exact2d _upsample_nearest_exact3d pixel_shuffle pixel_unshuffle "
        "channel_shuffle native_channel_shuffle repeat repeat_interleave tile roll flip movedim "
        "constant_pad_nd reflection_pad1d reflection_pad2d reflection_pad3d replication_pad1d "
        "replication_pad2d replication_pad3d _pad_circular pad index index_select gather take "
        "take_along_dim _unsafe_index index_put _index_put_impl index_copy index_fill scatter "
        "masked_scatter select_scatter slice_scatter diagonal_scatter as_strided_scatter "
        "unfold diagonal diag_embed tril triu embedding fill zero set resize resize_as empty "
        "empty_like empty_strided new_empty new_empty_strided zeros zeros_like new_zeros ones "
        "ones_like new_ones full full_like new_full arange linspace logspace eye scalar_tensor "
        "_efficientzerotensor rand rand_like randn randn_like randint randint_like randperm "
        "bernoulli uniform normal native_dropout dropout _local_scalar_dense item sym_size "
        "sym_stride sym_numel sym_storage_offset is_nonzero _assert_async _assert_scalar "
        "_functional_assert_async _assert_tensor_metadata record_stream _has_compatible_shallow_"
        "copy_type"
    ).split()
)


def conv_macs(
    x_shape: Sequence[int], w_shape: Sequence[int], out_shape: Sequence[int], transposed: bool
) -> int:
    """Dense MACs of one convolution (``FlopCounterMode``'s FLOPs / 2, bias excluded).

    Args:
        x_shape: input ``[N, C_in, *S_in]``.
        w_shape: weight ``[C_out, C_in/G, *K]`` (transposed: ``[C_in, C_out/G, *K]``).
        out_shape: output ``[N, C_out, *S_out]``.
        transposed: whether the conv is transposed.
    """
    spatial = x_shape[2:] if transposed else out_shape[2:]
    return x_shape[0] * math.prod(spatial) * math.prod(w_shape)


def conv_fanout_1d(
    in_size: int,
    out_size: int,
    kernel: int,
    stride: int,
    padding: int,
    dilation: int,
    transposed: bool,
) -> list[int]:
    """How many (output position, kernel tap) pairs each input position reaches, along one dim.

    Regular conv: ``f(i) = #{(o, k): o·stride + k·dilation − padding = i}``; transposed conv:
    ``f(i) = #{k: 0 <= i·stride + k·dilation − padding < out_size}``; ``0 <= o < out_size``,
    ``0 <= k < kernel``.
    """
    fan = [0] * in_size
    if transposed:
        for i in range(in_size):
            base = i * stride - padding
            fan[i] = sum(1 for k in range(kernel) if 0 <= base + k * dilation < out_size)
        return fan
    for o in range(out_size):
        base = o * stride - padding
        for k in range(kernel):
            i = base + k * dilation
            if 0 <= i < in_size:
                fan[i] += 1
    return fan


@dataclass
class _Row:
    values: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNT_COLUMNS, 0))
    synops_parts: list[torch.Tensor] = field(default_factory=list)
    shift_parts: list[torch.Tensor | int] = field(default_factory=list)
    # Tensor-valued parts of other columns (mixed tensors' dense MACs, the spike operand's
    # dense-equivalent MACs), resolved with the others in one sync.
    macs_parts: list[torch.Tensor | int] = field(default_factory=list)
    spike_mac_parts: list[torch.Tensor | int] = field(default_factory=list)
    rate_parts: list[torch.Tensor | float] = field(default_factory=list)


@dataclass
class _Firing:
    neuron_type: str
    count_min: int
    count_max: int
    histogram: torch.Tensor
    outside: torch.Tensor  # elements outside [count_min, count_max]: a broken neuron contract


_Border = tuple[int, torch.Tensor | None, torch.Tensor | None]


#: Most count levels a spike source may span (a wider observed range is analog output).
_MAX_LEVELS = 1 << 16


def _observed_range(output: torch.Tensor, step: float) -> tuple[int, int]:
    """The count range seen in ``output`` (in steps), widened to include ``[0, 1]``."""
    lo_t, hi_t = torch.aminmax(output.detach().float() if output.dtype == torch.bool else output)
    lo_v, hi_v = float(lo_t) / step, float(hi_t) / step
    if not (math.isfinite(lo_v) and math.isfinite(hi_v)):
        return 0, _MAX_LEVELS + 1  # NaN / inf: refused as analog by the span

    def level(value: float, outward: Callable[[float], int]) -> int:
        # a value on the grid is step * k up to the float rounding of value / step
        near = round(value)
        return near if abs(value - near) < 1e-3 else outward(value)

    return min(0, level(lo_v, math.floor)), max(1, level(hi_v, math.ceil))


def _largest(values: list[Any]) -> Any:
    """max() of Python integers and 0-dim tensors (a tensor as soon as one is)."""
    if all(isinstance(v, int) for v in values):
        return max(values, default=0)
    result = torch.as_tensor(values[0])
    for v in values[1:]:
        result = torch.maximum(result, torch.as_tensor(v, device=result.device))
    return result


def _counts_select(x: torch.Tensor, info: SpikeInfo, dim: int, index: torch.Tensor) -> torch.Tensor:
    """The counts of ``x.index_select(dim, index)``, without the counts of the whole tensor."""
    if info.counts is not None:
        return info.counts.index_select(dim, index)
    part = x.index_select(dim, index)
    return part if info.step == 1 else torch.round(part / info.step)


@dataclass
class _FanOut:
    """A conv's input fan-out ``F = f_0 ⊗ f_1 ⊗ …`` in the forms ``_conv_synops`` uses.

    Attributes:
        map: the full map ``F`` (float64, the input's spatial shape).
        constant: its value where it is the same at every position, else None.
        border: 2-D only, ``f_d = m_d − δ_d`` with ``m_d = max f_d``: per dim ``(m_d,
            positions where δ_d ≠ 0, δ_d there)`` (int64), when those rows and columns hold
            fewer elements than the map; else None.
    """

    map: torch.Tensor
    constant: int | None
    border: tuple[_Border, _Border] | None

    @classmethod
    def build(cls, vectors: list[list[int]], device: torch.device) -> _FanOut:
        fan_map = torch.ones((), dtype=torch.float64, device=device)
        for f in vectors:
            fan_map = fan_map.unsqueeze(-1) * torch.tensor(f, dtype=torch.float64, device=device)
        constant: int | None = None
        if all(f and min(f) == max(f) for f in vectors):
            constant = math.prod(f[0] for f in vectors)
        border = None
        if constant is None and len(vectors) == 2 and all(vectors):
            parts: list[_Border] = []
            for f in vectors:
                top = max(f)
                where = [i for i, v in enumerate(f) if v != top]
                if where:
                    idx = torch.tensor(where, dtype=torch.int64, device=device)
                    deficit = torch.tensor([top - f[i] for i in where], device=device)
                    parts.append((top, idx, deficit))
                else:
                    parts.append((top, None, None))
            height, width = len(vectors[0]), len(vectors[1])
            n_rows = 0 if parts[0][1] is None else parts[0][1].numel()
            n_cols = 0 if parts[1][1] is None else parts[1][1].numel()
            if n_rows * width + height * n_cols < height * width:
                border = (parts[0], parts[1])
        return cls(fan_map, constant, border)


#: Fan-out maps by conv geometry and device, shared by every profile (a network's geometries
#: repeat from one pass to the next; building them took a visible share of a small pass).
_FANOUTS: dict[tuple[Any, ...], _FanOut] = {}
_FANOUT_CACHE_SIZE = 512


class OpCounter(TorchDispatchMode):
    """Dispatch mode that counts every aten operator of a forward pass, per module.

    Use :func:`energy.profile` rather than this class directly. Entering the counter installs
    forward hooks on ``model``'s modules; leaving removes them.

    Args:
        model: the network whose modules are tracked.
        convention: ``"bitplane"`` or ``"count"`` (see the module docstring).
        memory: also count memory traffic.
        modules: ``list(model.modules())`` where the caller has it already.
    """

    def __init__(
        self,
        model: nn.Module,
        convention: str = "bitplane",
        memory: bool = False,
        modules: list[nn.Module] | None = None,
    ):
        super().__init__()
        if convention not in CONVENTIONS:
            raise ValueError(f"convention={convention!r}: expected one of {CONVENTIONS}")
        _register_foreign()
        self.model = model
        self.convention = convention
        self.memory = bool(memory)
        self._stack: list[str] = []
        self._neuron_depth = 0
        self._marks: WeakIdKeyDictionary = WeakIdKeyDictionary()
        self._rows: dict[tuple[str, str, str, str], _Row] = {}
        self._firing: dict[str, _Firing] = {}
        self._rules: dict[int, Callable[..., None] | None] = {}
        self._has_marks = False  # WeakIdKeyDictionary.__len__ is slow: test this flag instead
        self._tables: dict[tuple[Any, ...], Any] = {}
        self._suspended = False  # this mode is off the dispatch stack while a neuron runs
        self._handles: list[Any] = []
        self._neuron_input: Any = None
        self._weight_storages: set[int] | None = None
        # Linear biases: aten splits a Linear on a non-contiguous input into mm + add(bias);
        # that add is the layer's bias, billed as bias_adds on the matmul's row (see _bias_add).
        self._linear_biases = {
            id(m.bias)
            for m in (model.modules() if modules is None else modules)
            if isinstance(m, nn.Linear) and m.bias is not None
        }
        self._last_linear: tuple[str, _Row] | None = None
        self._preserving = spike_preserving_ops()
        self._marked_storages: set[int] = set()  # storages holding a marked tensor (in-place)
        self._written: dict[int, list[tuple[int, str]]] = {}  # per op: the arguments it writes
        self._encoding_row: _Row | None = None  # the recipes' encoding layer (first linear op)
        self._unknown: dict[tuple[str, str], int] = {}  # (module, aten op) -> calls, no rule
        self._analog: dict[str, tuple[str, int, int]] = {}  # sources that emitted off-grid values
        self._fastpath: bool | None = None
        self._opaque: list[str] = []  # spike sources with weighted submodules of their own
        self._modules: dict[int, tuple[str, SpikeSource | None]] = {}

    # ------------------------------------------------------------------ results (other)
    def unknown_ops(self) -> list[dict[str, Any]]:
        """aten operators the counter has no rule for: ``op``, ``module``, ``calls``."""
        return [
            {"op": op, "module": module, "calls": calls}
            for (module, op), calls in sorted(self._unknown.items(), key=lambda kv: kv[0][::-1])
        ]

    def opaque_sources(self) -> list[str]:
        """Spike sources with weighted submodules (e.g. a recurrent linear) that ran inside
        them: like every operator inside a neuron, theirs are not counted."""
        return list(self._opaque)

    def analog_sources(self) -> list[dict[str, Any]]:
        """Spike sources whose output was off their grid (billed as dense)."""
        return [
            {"name": name, "module_type": kind, "off_grid": off, "elements": n}
            for name, (kind, off, n) in self._analog.items()
        ]

    def mark_inputs(self, tensors: Sequence[Any], rule: str) -> list[int]:
        """Mark the model inputs that satisfy ``rule`` as spike tensors (before the pass).

        ``"binary"``: every value is 0 or 1; ``"integer"``: every value is an integer (the
        range seen). Returns the positions of the floating-point inputs that did not qualify.
        """
        if rule not in SPIKE_INPUT_RULES:
            raise ValueError(f"spike_inputs={rule!r}: expected None or one of {SPIKE_INPUT_RULES}")
        refused = []
        for position, t in enumerate(tensors):
            if not isinstance(t, torch.Tensor) or t.is_complex():
                continue
            v = t.detach()
            if v.numel() == 0:
                continue
            lo_t, hi_t = torch.aminmax(v if v.is_floating_point() else v.double())
            lo, hi = float(lo_t), float(hi_t)
            fits = lo >= 0 and hi <= 1 if rule == "binary" else hi - lo <= _MAX_LEVELS
            if not (math.isfinite(lo) and math.isfinite(hi) and fits):  # no input has these
                refused.append(position)
                continue
            lo_i, hi_i = (
                (0, 1) if rule == "binary" else (min(0, math.floor(lo)), max(1, math.ceil(hi)))
            )
            hist, _, off_grid = grid_histogram(v, 1.0, lo_i, hi_i)  # off the grid: not integers
            if int(off_grid):
                refused.append(position)
                continue
            self._mark(t, SpikeInfo(None, lo_i, hi_i, f"input {position}", hist))
        return refused

    # ------------------------------------------------------------------ module tracking
    def __enter__(self) -> OpCounter:
        # One pair of global module hooks (not one pair per module: installing and removing
        # hundreds of handles cost more than a small network's pass); modules of other models
        # are ignored.
        self._modules = {}
        for name, module in self.model.named_modules():
            qualified = name or ROOT
            source = find_spike_source(module)
            if source is not None and any(
                True for child in module.children() for _ in child.parameters()
            ):
                self._opaque.append(qualified)  # weights inside a neuron: not counted
            self._modules[id(module)] = (qualified, source)
        self._handles.append(register_module_forward_pre_hook(self._pre_hook))
        self._handles.append(register_module_forward_hook(self._post_hook, always_call=True))
        # nn.MultiheadAttention / TransformerEncoderLayer take a fused fast path under no_grad
        # (aten._native_multi_head_attention, _transformer_encoder_layer_fwd) that hides their
        # linears and matmuls; the regular path computes the same values op by op.
        self._fastpath = torch.backends.mha.get_fastpath_enabled()
        torch.backends.mha.set_fastpath_enabled(False)
        return super().__enter__()

    def __exit__(self, *exc: Any) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles.clear()
        if self._fastpath is not None:
            torch.backends.mha.set_fastpath_enabled(self._fastpath)
            self._fastpath = None
        self._resume()  # a neuron whose post-hook never ran must not leave the mode off
        super().__exit__(*exc)

    def _suspend(self) -> None:
        """Take this mode off the dispatch stack while a neuron runs.

        Nothing inside a neuron is billed except its update count, and a neuron may run many
        small operators (``neurons``' signed neurons run chunked table look-ups): skipping
        them in C++ instead of in ``__torch_dispatch__`` is most of the counter's speed on
        SNNs. Only done when this mode is the innermost one (another mode entered inside it
        keeps seeing every operator; the neuron's operators are then skipped by depth).
        """
        if _get_current_dispatch_mode() is self:
            _pop_mode()
            self._suspended = True

    def _resume(self) -> None:
        if self._suspended:
            self._suspended = False
            _push_mode(self)

    def _pre_hook(self, module: nn.Module, inputs: Any) -> None:
        entry = self._modules.get(id(module))
        if entry is None:
            return
        self._stack.append(entry[0])
        if entry[1] is not None:
            if self._neuron_depth == 0:
                self._neuron_input = inputs[0] if inputs else None
                self._suspend()
            self._neuron_depth += 1

    def _post_hook(self, module: nn.Module, inputs: Any, output: Any) -> None:
        entry = self._modules.get(id(module))
        if entry is None:
            return
        name, source = entry
        if self._stack and self._stack[-1] == name:
            self._stack.pop()
        if source is None:
            return
        # Record while still "inside" the neuron, so the bookkeeping ops are not billed.
        # A neurons node in calibration mode is its ANN activation: its output is dense.
        calibrating = bool(getattr(module, "calibrating", False))
        try:
            if self._neuron_depth == 1 and not calibrating:
                spikes = source.spikes(output)
                if spikes is not None:
                    self._record_neuron(name, module, spikes, source)
        finally:
            self._neuron_depth -= 1
            if self._neuron_depth == 0:
                self._resume()

    def _is_weight(self, t: torch.Tensor) -> bool:
        """Whether ``t`` is (a view of) one of the model's parameters or buffers."""
        if self._weight_storages is None:
            self._weight_storages = {
                p.untyped_storage().data_ptr()
                for p in (*self.model.parameters(), *self.model.buffers())
            }
        return t.untyped_storage().data_ptr() in self._weight_storages

    @property
    def _current(self) -> str:
        return self._stack[-1] if self._stack else ROOT

    # ------------------------------------------------------------------ bookkeeping
    def _row(self, op: str, category: str, kind: str, name: str | None = None) -> _Row:
        key = (name or self._current, op, category, kind)
        row = self._rows.get(key)
        if row is None:
            row = self._rows[key] = _Row()
        row.values["calls"] += 1
        return row

    def _lookup(self, t: Any) -> SpikeInfo | None:
        """The tensor's info, a concatenation kept as parts made explicit."""
        info = self._raw_lookup(t)
        return info if info is None or info.parts is None else info.materialized(t)

    def _raw_lookup(self, t: Any) -> SpikeInfo | None:
        """The tensor's info as marked (linear consumers bill a concatenation's parts)."""
        if not self._has_marks or not isinstance(t, torch.Tensor):
            return None
        return self._marks.get(t)

    def _kind(self, info: SpikeInfo | None) -> str:
        if info is None:
            return "dense"
        mixed = info.dense is not None or (info.parts is not None and info.dense_parts > 0)
        return f"{info.label}+dense" if mixed else info.label

    def _level_tables(self, info: SpikeInfo, device: torch.device) -> Any:
        """Cached :func:`energy.spikes.level_tables` for ``info``'s count range."""
        key = (info.count_min, info.count_max, device)
        tables = self._tables.get(key)
        if tables is None:
            tables = level_tables(info.count_min, info.count_max, self.convention, device)
            self._tables[key] = tables
        return tables

    def _element_costs(self, counts: torch.Tensor, info: SpikeInfo) -> torch.Tensor:
        """Per-element cost ``c(n)`` of ``counts`` (the counts of ``info``'s tensor, or a part)."""
        popcounts = None
        if self.convention == "bitplane":
            key = ("popcount", info.level_max, counts.device)
            popcounts = self._tables.get(key)
            if popcounts is None:
                popcounts = popcount_table(info.level_max, counts.device).to(torch.uint8)
                self._tables[key] = popcounts
        return element_costs(counts, info.level_max, self.convention, popcounts)

    def _sum_dtype(self, info: SpikeInfo, terms: int) -> torch.dtype:
        """int32 where a sum of ``terms`` element costs cannot overflow it, else int64."""
        top = info.level_max if self.convention == "count" else info.level_max.bit_length()
        return torch.int32 if terms * top < 2**31 else torch.int64

    def _histogram_summary(self, info: SpikeInfo) -> tuple[int, int, int, int]:
        """``(Σ h·|n|, Σ h·popcount(|n|), P_+, P_-)`` of a CPU histogram, in Python integers (a
        few levels: cheaper than a handful of tiny torch ops). Cached per histogram: views of
        a spike tensor share it."""
        hist = info.histogram
        assert hist is not None
        key = ("summary", id(hist), info.count_min)
        cached = self._tables.get(key)
        if cached is None or cached[0] is not hist:
            counts = hist.tolist()
            levels = range(info.count_min, info.count_min + len(counts))
            pairs = [(h, n) for h, n in zip(counts, levels, strict=True) if h]
            top = max((n for _, n in pairs), default=0)
            bottom = min((n for _, n in pairs), default=0)
            summary = (
                sum(h * abs(n) for h, n in pairs),
                sum(h * abs(n).bit_count() for h, n in pairs),
                max(top, 0).bit_length(),
                max(-bottom, 0).bit_length(),
            )
            cached = self._tables[key] = (hist, summary)
        return cached[1]

    def _histogram_costs(self, info: SpikeInfo) -> Any:
        """``Σ_i c(n_i)`` of a tensor with a known histogram, ``Σ h·cost`` over the levels: a
        Python integer on CPU, elsewhere a 0-dim int64 tensor (no device sync per operator)."""
        hist = info.histogram
        assert hist is not None
        if hist.is_cpu:
            return self._histogram_summary(info)[0 if self.convention == "count" else 1]
        cost, _, _ = self._level_tables(info, hist.device)
        return (hist * cost).sum()

    def _cost_total(self, t: torch.Tensor, info: SpikeInfo) -> torch.Tensor:
        """``Σ_i c(n_i)`` over the whole tensor: a 0-dim int64 tensor (no device sync).

        From the histogram when it is known (a dot product over the levels), else one pass.
        """
        if info.histogram is not None:
            return self._histogram_costs(info)
        counts = info.counts_of(t)
        return self._element_costs(counts, info).sum(dtype=torch.int64)

    def _cost_map(
        self, counts: torch.Tensor, info: SpikeInfo, dim: tuple[int, ...]
    ) -> torch.Tensor:
        """``Σ c(n)`` of ``counts`` over ``dim`` (integer tensor of the remaining dims)."""
        per = self._element_costs(counts, info)
        terms = math.prod(counts.shape[d] for d in dim)
        return per.sum(dim=dim, dtype=self._sum_dtype(info, terms))

    def _plane_pair(self, t: torch.Tensor, info: SpikeInfo) -> tuple[Any, Any]:
        """``(P_+, P_-)`` = ``(bit_length(max n^+), bit_length(max n^-))`` of a spike tensor:
        Python integers from a CPU histogram, else 0-dim tensors from the levels present in its
        histogram or from its min and max (no sync)."""
        hist = info.histogram
        if hist is not None and hist.is_cpu:
            return self._histogram_summary(info)[2:]
        if hist is not None:  # the levels present
            _, planes_pos, planes_neg = self._level_tables(info, hist.device)
            present = hist > 0
            return (planes_pos * present).max(), (planes_neg * present).max()
        counts = info.counts_of(t).detach()
        if counts.numel() == 0:
            return 0, 0
        lo, hi = torch.aminmax(counts)
        _, planes_pos, planes_neg = self._level_tables(info, counts.device)
        top = info.count_max - info.count_min
        # planes_* are indexed by level - count_min; max n^+ and max n^- lie in the range.
        hi_index = (hi.clamp_min(0) - info.count_min).clamp(0, top).long()
        lo_index = (lo.clamp_max(0) - info.count_min).clamp(0, top).long()
        return planes_pos[hi_index], planes_neg[lo_index]

    def _shift_adds(self, t: torch.Tensor, info: SpikeInfo, outputs: int) -> torch.Tensor | int:
        """Plane-combining additions: ``(P_+ + P_- - 1)·outputs`` (0 under ``count``).

        ``P_± = bit_length(max n^±)`` over the whole tensor, as ``neurons.bitplane`` splits the
        positive and negative parts into the planes the data needs; read from the histogram
        when it is known (the levels present), else from the tensor's min and max. A
        concatenation kept as parts takes the largest of its spike parts' planes.
        """
        if self.convention != "bitplane":
            return 0
        if info.parts is not None:
            pairs = [self._plane_pair(p, i) for p, i in info.parts if i is not None]
            pos = _largest([p for p, _ in pairs])
            neg = _largest([n for _, n in pairs])
        else:
            pos, neg = self._plane_pair(t, info)
        planes = pos + neg
        if isinstance(planes, int):
            return max(planes - 1, 0) * outputs
        return (planes - 1).clamp_min(0) * outputs

    def _act_memory(self, row: _Row, t: torch.Tensor, info: SpikeInfo | None) -> None:
        if info is None:
            row.values["act_values"] += t.numel()
        else:
            row.values["spike_bits"] += t.numel() * info.storage_bits

    def _mark(self, t: torch.Tensor, info: SpikeInfo) -> None:
        self._marks[t] = info
        self._has_marks = True
        self._marked_storages.add(t.untyped_storage().data_ptr())

    def _record_neuron(
        self, name: str, module: nn.Module, output: torch.Tensor, source: SpikeSource
    ) -> None:
        """Bill the neuron update of a spike source and mark its output, if it is on its grid.

        One pass over the output (:func:`energy.spikes.grid_histogram`) gives the histogram of
        its counts ``round(output / step)`` (the firing statistics, and the costs of every
        consumer that sees the whole tensor) and the number of values off the grid: an output
        with any is analog, hence dense, whatever the module's class.
        """
        step = source.step_of(module)
        declared = source.range_of(module)
        if declared is not None:
            lo, hi = declared
        elif output.numel() and step is not None:
            lo, hi = _observed_range(output, step)
        else:
            lo, hi = 0, 1
        inp = getattr(self, "_neuron_input", None)
        in_info = self._lookup(inp)
        row = self._row(type(module).__name__, "neuron", self._kind(in_info), name)
        row.values["neuron_updates"] += output.numel()
        if self.memory and isinstance(inp, torch.Tensor):
            self._act_memory(row, inp, in_info)
        if step is None or hi - lo > _MAX_LEVELS:
            off_grid = output.numel()  # no grid, or counts beyond any neuron's: analog values
        else:
            hist, outside, off = grid_histogram(output, step, lo, hi)
            off_grid = int(off)
        if self.memory:  # the output: spikes of (hi - lo) levels, or dense values
            if off_grid:
                row.values["act_values"] += output.numel()
            else:
                row.values["spike_bits"] += output.numel() * max(1, (hi - lo).bit_length())
        if off_grid:  # analog values: a dense output (one sync per source call)
            prev = self._analog.get(name)
            seen = (prev[1], prev[2]) if prev else (0, 0)
            self._analog[name] = (
                type(module).__name__,
                seen[0] + off_grid,
                seen[1] + output.numel(),
            )
            return
        self._mark(output, SpikeInfo(None, lo, hi, name, hist, step))
        prev = self._firing.get(name)
        if prev is None:
            self._firing[name] = _Firing(type(module).__name__, lo, hi, hist, outside)
        elif (prev.count_min, prev.count_max) == (lo, hi):
            prev.histogram = prev.histogram + hist
            prev.outside = prev.outside + outside
        else:  # an observed range that moved between calls: align both histograms
            new_lo, new_hi = min(lo, prev.count_min), max(hi, prev.count_max)
            prev.histogram = align_histogram(prev.histogram, prev.count_min, new_lo, new_hi) + \
                align_histogram(hist, lo, new_lo, new_hi)  # fmt: skip
            prev.count_min, prev.count_max = new_lo, new_hi
            prev.outside = prev.outside + outside

    # ------------------------------------------------------------------ dispatch
    def __torch_dispatch__(self, func: Any, types: Any, args: tuple = (), kwargs: Any = None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        if self._neuron_depth:
            return out
        # Keyed by id: OpOverload.__hash__ is slow, and overloads are process-lifetime singletons.
        key = id(func)
        try:
            rule = self._rules[key]
        except KeyError:
            rule = self._rules[key] = self._classify(func)
        if rule is not None:
            rule(func, args, kwargs, out)
        return out

    def _classify(self, func: Any) -> Callable[..., None] | None:
        packet = func._overloadpacket
        name = packet.__name__
        base = name[:-1] if name.endswith("_") and not name.startswith("_") else name
        mutates = func._schema.is_mutable
        cost: Callable[..., None] | None = None
        if base in ("convolution", "_convolution"):
            cost = self._conv
        elif base in ("mm", "addmm", "bmm", "baddbmm", "mv", "addmv", "dot"):
            cost = self._matmul  # in-place addmm_ / baddbmm_ / addmv_ too
        elif base == "linear":
            cost = self._linear
        elif base in _FUSED_ATTENTION:
            cost = self._attention
        elif base == "mkldnn_rnn_layer":
            cost = self._rnn_layer
        elif base in _NORMS:
            cost = self._norm
        elif base in _SOFTMAX:
            cost = self._softmax
        if cost is not None and not mutates:
            return cost
        rules: list[Callable[..., None]] = [] if cost is None else [cost]
        if packet in self._preserving:
            rules.append(self._preserve_rule(self._preserving[packet]))
        if cost is None:
            if base in _ELEMENTWISE_PER_OUTPUT:
                rules.append(self._elementwise_rule(base, _ELEMENTWISE_PER_OUTPUT[base], None))
            elif base in _REDUCTIONS:
                per_in, per_out = _REDUCTIONS[base]
                rules.append(self._elementwise_rule(base, per_out, per_in))
            elif base in _MAX_POOL:
                rules.append(self._pool_rule(base, compare=True))
            elif base in _AVG_POOL:
                rules.append(self._pool_rule(base, compare=False))
            elif base in _ACCUMULATING:
                rules.append(self._accumulate_rule(base))
        counted = bool(rules) or base in _FREE or name in _FREE
        if mutates:
            written = [
                (i, arg.name)
                for i, arg in enumerate(func._schema.arguments)
                if arg.alias_info is not None and arg.alias_info.is_write
            ]
            if written:
                self._written[id(func)] = written
                rules.append(self._mutated)
        if not counted:  # no rule and not free: listed, never a silent zero
            rules.append(self._unknown_rule(name))
        if not rules:
            return None
        if len(rules) == 1:
            return rules[0]

        def combined(func: Any, args: tuple, kwargs: dict, out: Any) -> None:
            for rule in rules:
                rule(func, args, kwargs, out)

        return combined

    def _accumulate_rule(self, op: str) -> Callable[..., None]:
        """Scatter-style accumulation: one addition (a multiplication for ``prod``) per source
        element of ``index_add``, ``scatter_add``, ``scatter_reduce``, ``index_put(...,
        accumulate=True)`` and ``scatter(..., reduce=...)``; the plain writes are free."""

        def rule(func: Any, args: tuple, kwargs: dict, out: Any) -> None:
            if op in ("index_put", "_index_put_impl"):
                accumulate = args[3] if len(args) > 3 else kwargs.get("accumulate", False)
                source = args[2] if len(args) > 2 else kwargs.get("values")
                if not accumulate:
                    return
            elif op == "scatter":
                reduce = args[4] if len(args) > 4 else kwargs.get("reduce")
                if reduce is None:
                    return
                source = args[3] if isinstance(args[3], torch.Tensor) else args[2]
            else:  # index_add, scatter_add, scatter_reduce: (self, dim, index, source, ...)
                source = args[3] if len(args) > 3 else kwargs.get("source", kwargs.get("src"))
                reduce = args[4] if op == "scatter_reduce" and len(args) > 4 else "sum"
            n = source.numel() if isinstance(source, torch.Tensor) else 0
            row = self._row(op, "elementwise", self._kind(self._lookup(source)))
            if op == "scatter_reduce" and reduce == "prod":
                row.values["muls"] += n
            else:
                row.values["adds"] += n

        return rule

    # ------------------------------------------------------------------ rules
    def _unknown_rule(self, name: str) -> Callable[..., None]:
        def rule(func: Any, args: tuple, kwargs: dict, out: Any) -> None:
            key = (self._current, name)
            self._unknown[key] = self._unknown.get(key, 0) + 1

        return rule

    def _mutated(self, func: Any, args: tuple, kwargs: dict, out: Any) -> None:
        """An in-place op changed values: every spike tensor that shares the written memory is
        looked at again (a scalar rescaling of the whole tensor folds into its step; otherwise
        its values must still be integer multiples of its step, which then give its counts)."""
        if not self._has_marks:
            return
        for index, arg_name in self._written[id(func)]:
            target = args[index] if index < len(args) else kwargs.get(arg_name)
            if not isinstance(target, torch.Tensor):
                continue
            storage = target.untyped_storage().data_ptr()
            if storage not in self._marked_storages:
                continue
            for t, info in list(self._marks.items()):
                if t.untyped_storage().data_ptr() != storage:
                    continue
                if t is target and arg_name == "out":
                    continue  # the op's result, marked (or not) by the op's own rule
                new = self._after_mutation(func, args, t is target, t, info)
                if new is None:
                    del self._marks[t]
                else:
                    self._marks[t] = new

    def _after_mutation(
        self, func: Any, args: tuple, is_target: bool, t: torch.Tensor, info: SpikeInfo
    ) -> SpikeInfo | None:
        name = func._overloadpacket.__name__
        factor = None  # an in-place rescaling by a nonzero scalar: values · factor
        if name in ("mul_", "div_") and len(args) > 1:
            value = scalar_value(args[1], self._lookup)
            if value:
                factor = value if name == "mul_" else 1 / value
        plain = info.dense is None and info.parts is None and info.step is not None
        if is_target and factor is not None and plain:
            return rescaled(info, factor)  # the whole tensor: no pass needed
        if info.step is None or info.dense is not None or info.parts is not None or not t.numel():
            return None
        v = t.detach()
        if not v.is_floating_point():
            v = v.float()
        steps = [info.step]
        if factor is not None:  # a view of the scaled memory: on the scaled grid first
            steps.insert(0, info.step * abs(factor))
        for step in steps:
            counts = v if step == 1 else torch.round(v / step)
            on = torch.round(v) == v if step == 1 else counts * step == v
            if bool(on.all()):
                lo_t, hi_t = torch.aminmax(counts)
                lo = min(info.count_min, math.floor(float(lo_t)))
                hi = max(info.count_max, math.ceil(float(hi_t)))
                return SpikeInfo(None, lo, hi, info.source, None, step)
        return None

    def _preserve_rule(self, condition: Callable[..., bool] | None) -> Callable[..., None]:
        def rule(func: Any, args: tuple, kwargs: dict, out: Any) -> None:
            if not self._has_marks or not args:
                return
            # Quick reject before the pytree walk: the first input (of cat/stack: any tensor of
            # the list; of where and mul: any operand) must be a spike tensor for the output to
            # be one.
            first = args[0]
            if isinstance(first, (list, tuple)):
                if not any(isinstance(a, torch.Tensor) and a in self._marks for a in first):
                    return
            elif func._overloadpacket in _ANY_OPERAND:
                if not any(isinstance(a, torch.Tensor) and a in self._marks for a in args):
                    return
            elif isinstance(first, torch.Tensor) and first not in self._marks:
                return
            if condition is not None and not condition(args, kwargs):
                return
            for tensor, info in propagate(func, args, kwargs, out, self._raw_lookup):
                self._mark(tensor, info)

        return rule

    def _elementwise_rule(
        self,
        op: str,
        per_out: tuple[int, int, int, int],
        per_in: tuple[int, int, int, int] | None,
    ) -> Callable[..., None]:
        def rule(func: Any, args: tuple, kwargs: dict, out: Any) -> None:
            first = args[0] if args else None
            result = out[0] if isinstance(out, (tuple, list)) else out
            if not isinstance(result, torch.Tensor):
                return
            if op == "add" and self._bias_add(args, result):
                return
            n_out = result.numel()
            n_in = first.numel() if isinstance(first, torch.Tensor) else n_out
            in_info = self._lookup(first)
            row = self._row(op, "elementwise", self._kind(in_info))
            v = row.values
            v["macs"] += per_out[0] * n_out
            v["adds"] += per_out[1] * n_out
            v["muls"] += per_out[2] * n_out
            v["specials"] += per_out[3] * n_out
            if per_in is not None:
                v["macs"] += per_in[0] * n_in
                v["adds"] += per_in[1] * n_in
                v["muls"] += per_in[2] * n_in
                v["specials"] += per_in[3] * n_in
            if self.memory:
                for a in args:
                    if isinstance(a, torch.Tensor):
                        self._act_memory(row, a, self._lookup(a))
                v["act_values"] += n_out

        return rule

    def _bias_add(self, args: tuple, result: torch.Tensor) -> bool:
        """Bill ``add(mm_out, linear.bias)`` as the bias of the matmul just run in this module."""
        if len(args) < 2 or id(args[1]) not in self._linear_biases or self._last_linear is None:
            return False
        name, row = self._last_linear
        if name != self._current:
            return False
        row.values["bias_adds"] += result.numel()
        if self.memory:
            row.values["weight_values"] += args[1].numel()
        return True

    def _pool_rule(self, op: str, compare: bool) -> Callable[..., None]:
        def rule(func: Any, args: tuple, kwargs: dict, out: Any) -> None:
            result = out[0] if isinstance(out, (tuple, list)) else out
            kernel = args[1] if len(args) > 1 else kwargs.get("kernel_size")
            taps = math.prod(kernel) if isinstance(kernel, (list, tuple)) else int(kernel)
            in_info = self._lookup(args[0])
            row = self._row(op, "elementwise", self._kind(in_info))
            n_out = result.numel()
            if compare:
                row.values["adds"] += (taps - 1) * n_out
            else:
                row.values["adds"] += taps * n_out
                row.values["muls"] += n_out
            if self.memory:
                self._act_memory(row, args[0], in_info)
                row.values["act_values"] += n_out

        return rule

    def _fanout_map(
        self,
        in_spatial: Sequence[int],
        out_spatial: Sequence[int],
        kernel: Sequence[int],
        stride: Sequence[int],
        padding: Sequence[int],
        dilation: Sequence[int],
        transposed: bool,
        device: torch.device,
    ) -> _FanOut:
        """The fan-out ``F[pos] = Π_d f_d(pos_d)`` of a conv's input positions (cached)."""
        key = (
            tuple(in_spatial),
            tuple(out_spatial),
            tuple(kernel),
            tuple(stride),
            tuple(padding),
            tuple(dilation),
            transposed,
            device,
        )
        fan = _FANOUTS.get(key)
        if fan is None:

            def per_dim(values: Sequence[int], d: int) -> int:
                return values[d] if len(values) > 1 else values[0]

            vectors = [
                conv_fanout_1d(
                    in_spatial[d],
                    out_spatial[d],
                    kernel[d],
                    per_dim(stride, d),
                    per_dim(padding, d),
                    per_dim(dilation, d),
                    transposed,
                )
                for d in range(len(in_spatial))
            ]
            if len(_FANOUTS) >= _FANOUT_CACHE_SIZE:
                _FANOUTS.clear()
            fan = _FANOUTS[key] = _FanOut.build(vectors, device)
        return fan

    def _conv_synops(self, x: torch.Tensor, info: SpikeInfo, fan: _FanOut) -> torch.Tensor:
        """``Σ_i c(n_i)·F[pos_i]`` over the conv input (times ``C_out/G`` by the caller).

        Three exact evaluations, the cheapest that applies: a constant fan-out (1x1 convs,
        non-overlapping kernels) needs only the total ``Σ c``; a 2-D fan-out that is constant
        but for a few border rows and columns (stride-1 convs: ``f_d = m_d − δ_d``) needs the
        total and the costs of those rows and columns only, by

        ``Σ S·F = m_h·m_w·Σ S − m_w·Σ_h δ_h·R_h − m_h·Σ_w δ_w·C_w + Σ_{h,w} δ_h·δ_w·S``

        with ``S`` the per-position costs summed over batch and channels, ``R``/``C`` its row and
        column sums; otherwise the per-position costs ``S`` weighted by the full map. The first
        two read the total from the histogram where it is known.
        """
        if fan.constant is not None:
            return self._cost_total(x, info) * fan.constant
        values, step = (x, info.step) if info.counts is None else (info.counts, 1.0)
        if step is not None:  # CPU, 4-D: one fused pass over the values (neurons.kernels)
            fused = spike_cost_map(values, step, info.level_max, self.convention == "bitplane")
            if fused is not None:
                return (fused.to(torch.float64) * fan.map).sum()
        border = fan.border
        if border is not None and info.histogram is not None:
            (m_h, rows, d_rows), (m_w, cols, d_cols) = border
            synops = self._cost_total(x, info) * (m_h * m_w)
            if rows is not None:
                s_rows = self._cost_map(_counts_select(x, info, 2, rows), info, (0, 1))  # [r, W]
                r_sums = s_rows.sum(1, dtype=torch.int64)
                synops = synops - m_w * (d_rows * r_sums).sum()
                if cols is not None:
                    corner = s_rows.index_select(1, cols).to(torch.int64)
                    synops = synops + (d_rows.unsqueeze(1) * corner * d_cols).sum()
            if cols is not None:
                s_cols = self._cost_map(_counts_select(x, info, 3, cols), info, (0, 1))  # [H, c]
                c_sums = s_cols.sum(0, dtype=torch.int64)
                synops = synops - m_h * (d_cols * c_sums).sum()
            return synops
        spatial = self._cost_map(info.counts_of(x), info, (0, 1))
        return (spatial.to(torch.float64) * fan.map).sum()

    def _conv(self, func: Any, args: tuple, kwargs: dict, out: torch.Tensor) -> None:
        x, w, bias = args[0], args[1], args[2]
        stride, padding, dilation, transposed = args[3], args[4], args[5], bool(args[6])
        groups = int(args[8])
        dims = w.dim() - 2
        op = f"conv_transpose{dims}d" if transposed else f"conv{dims}d"
        info = self._raw_lookup(x)
        if info is not None and info.parts is not None and info.part_dim != 1:
            info = info.materialized(x)  # concatenated along a spatial dimension
        row = self._row(op, "linear", self._kind(info))
        v = row.values
        macs = conv_macs(x.shape, w.shape, out.shape, transposed)
        if info is None:
            v["macs"] += macs
            self._encoding(row, macs)
        else:
            self._encoding(row, 0)
            c_out_per_group = w.shape[1] if transposed else w.shape[0] // groups
            fan = self._fanout_map(
                x.shape[2:],
                out.shape[2:],
                w.shape[2:],
                stride,
                padding,
                dilation,
                transposed,
                x.device,
            )
            dense_macs: torch.Tensor | int = 0
            if info.parts is not None:  # a concatenation along channels, part by part
                spikes = [(p, i) for p, i in info.parts if i is not None]
                synops = sum(self._conv_synops(p, i.materialized(p), fan) for p, i in spikes)
                dense_channels = sum(p.shape[1] for p, i in info.parts if i is None)
                dense_macs = macs // x.shape[1] * dense_channels  # padding taps included
                v["macs"] += dense_macs
            else:
                synops = self._conv_synops(x, info, fan)
                if info.dense is not None:
                    dense_macs = self._mixed_conv_macs(x, info.dense, fan, macs, c_out_per_group)
                    row.macs_parts.append(dense_macs)
            row.synops_parts.append(synops * c_out_per_group)
            row.shift_parts.append(self._shift_adds(x, info, out.numel()))
            self._recipe_parts(row, x, info, macs, dense_macs)
        if bias is not None:
            v["bias_adds"] += out.numel()
        if self.memory:
            v["weight_values"] += w.numel() + (bias.numel() if bias is not None else 0)
            self._act_memory(row, x, info)
            v["act_values"] += out.numel()

    def _mixed_conv_macs(
        self, x: torch.Tensor, dense: torch.Tensor, fan: _FanOut, macs: int, c_out_per_group: int
    ) -> torch.Tensor:
        """MACs of the dense elements of a mixed conv input (0-dim int64, no sync).

        Where the dense part is whole channels (a concatenation along channels), they are the
        dense MACs of those channels, padding taps included, as for a dense input:
        ``macs · dense channels / C_in``. Otherwise each dense element costs its fan-out.
        """
        reduce = (0, *range(2, x.dim()))
        whole = dense.amin(dim=reduce)  # 1 for a channel that is dense everywhere
        channel_split = torch.equal(whole, dense.amax(dim=reduce)) if x.numel() else True
        if channel_split:
            per_channel = macs // x.shape[1]
            return (whole.sum() * per_channel).round().to(torch.int64)
        spatial = dense.sum(dim=(0, 1), dtype=torch.float64)
        return ((spatial * fan.map).sum() * c_out_per_group).round().to(torch.int64)

    def _encoding(self, row: _Row, dense_macs: int) -> None:
        """The first linear operator of the pass is the recipes' encoding layer: every call of
        that module's operator (each time step of a multi-step pass) bills its dense MACs."""
        if self._encoding_row is None:
            self._encoding_row = row
        if row is self._encoding_row:
            row.values["encoding_macs"] += dense_macs

    def _abs_total(self, t: torch.Tensor, info: SpikeInfo) -> Any:
        """``Σ_i |n_i|``: the spike count of a tensor (0-dim int64), for the rate recipe."""
        if self.convention == "count":
            return self._cost_total(t, info)
        hist = info.histogram
        if hist is not None and hist.is_cpu:
            return self._histogram_summary(info)[0]
        if hist is not None:
            key = ("abs-levels", info.count_min, info.count_max, hist.device)
            levels = self._tables.get(key)
            if levels is None:
                levels = torch.arange(info.count_min, info.count_max + 1, device=hist.device).abs()
                self._tables[key] = levels
            return (hist * levels).sum()
        return info.counts_of(t).detach().abs().sum(dtype=torch.float64).round().to(torch.int64)

    def _recipe_parts(
        self,
        row: _Row,
        t: torch.Tensor,
        info: SpikeInfo,
        macs: int,
        dense_macs: torch.Tensor | int,
    ) -> None:
        """A spike operand's dense-equivalent MACs and ``fr · FLOPs`` (the rate recipe's ACs:
        ``Σ|n| · macs / numel``, each element's mean fan-out times its count)."""
        row.spike_mac_parts.append(macs - dense_macs)
        if t.numel():
            total = self._abs_total(t, info)
            scale = macs / t.numel()
            row.rate_parts.append(
                total * scale if isinstance(total, int) else total.double() * scale
            )

    def _matmul(self, func: Any, args: tuple, kwargs: dict, out: torch.Tensor) -> None:
        name = func._overloadpacket.__name__.rstrip("_")  # addmm_ is addmm in place
        has_bias = name in ("addmm", "baddbmm", "addmv")
        a, b = (args[1], args[2]) if has_bias else (args[0], args[1])
        if name in ("mm", "addmm"):
            m, k, n = a.shape[0], a.shape[1], b.shape[1]
            batch = 1
        elif name in ("bmm", "baddbmm"):
            batch, m, k, n = a.shape[0], a.shape[1], a.shape[2], b.shape[2]
        elif name in ("mv", "addmv"):
            batch, m, k, n = 1, a.shape[0], a.shape[1], 1
        else:  # dot
            batch, m, k, n = 1, 1, a.shape[0], 1
        bias_values = args[0].numel() if has_bias else None
        self._linear_counts(name, a, b, batch * m * k * n, n, m, out.numel(), bias_values)

    def _linear(self, func: Any, args: tuple, kwargs: dict, out: torch.Tensor) -> None:
        x, w = args[0], args[1]
        bias = args[2] if len(args) > 2 else kwargs.get("bias")
        n_out = w.shape[0] if w.dim() == 2 else 1
        tokens = x.numel() // max(x.shape[-1], 1)
        bias_values = bias.numel() if isinstance(bias, torch.Tensor) else None
        macs = x.numel() * n_out
        self._linear_counts("linear", x, w, macs, n_out, tokens, out.numel(), bias_values)

    def _linear_counts(
        self,
        op: str,
        a: torch.Tensor | None,
        b: torch.Tensor,
        macs: int,
        fan_a: int,
        fan_b: int,
        outputs: int,
        bias_values: int | None,
        name: str | None = None,
        shape_only_values: int = 0,
    ) -> None:
        """Bill ``a @ b`` (``a`` None: a dense operand of ``shape_only_values`` values that exists
        only inside a fused kernel)."""
        info_a, info_b = self._raw_lookup(a), self._raw_lookup(b)
        kind = f"{self._kind(info_a)} x {self._kind(info_b)}"
        row = self._row(op, "linear", kind, name)
        self._last_linear = (name or self._current, row)
        v = row.values
        if info_a is None and info_b is None:
            v["macs"] += macs
            self._encoding(row, macs)
        else:
            self._encoding(row, 0)
            options = []
            for t, info, fan in ((a, info_a, fan_a), (b, info_b, fan_b)):
                if info is not None and t is not None:
                    synops = self._cost_total(t, info) * fan
                    options.append((synops, self._shift_adds(t, info, outputs), t, info, fan))
            if len(options) == 2:
                # Both operands are spikes: the cheaper one is streamed as events (one sync).
                (sa, ha, *_), (sb, hb, *_) = options
                options = [options[0] if bool(sa + ha <= sb + hb) else options[1]]
            synops, shifts, t, info, fan = options[0]
            row.synops_parts.append(synops)
            row.shift_parts.append(shifts)
            dense_macs: torch.Tensor | int = 0
            if info.parts is not None:  # a concatenation: its dense parts are MACs
                dense_macs = info.dense_parts * fan
                v["macs"] += dense_macs
            elif info.dense is not None:  # a mixed operand: its dense elements are MACs
                dense_macs = info.dense.sum(dtype=torch.float64).round().to(torch.int64) * fan
                row.macs_parts.append(dense_macs)
            self._recipe_parts(row, t, info, macs, dense_macs)
        if bias_values is not None:
            v["bias_adds"] += outputs
        if self.memory:
            for t, info in ((a, info_a), (b, info_b)):
                if isinstance(t, torch.Tensor) and self._is_weight(t):
                    v["weight_values"] += t.numel()
                elif isinstance(t, torch.Tensor):
                    self._act_memory(row, t, info)
            v["weight_values"] += bias_values or 0
            v["act_values"] += outputs + shape_only_values

    def _attention(self, func: Any, args: tuple, kwargs: dict, out: Any) -> None:
        q, k, v_ = args[0], args[1], args[2]
        batch, h_q, s_q, d = q.shape
        h_kv, s_k, d_v = k.shape[1], k.shape[2], v_.shape[3]
        rep = h_q // h_kv
        scores = batch * h_q * s_q * s_k
        name = self._current
        self._linear_counts("sdpa.qk", q, k, scores * d, s_k, s_q * rep, scores, None, name=name)
        mask = kwargs.get("attn_mask")
        if mask is None and len(args) > 3 and isinstance(args[3], torch.Tensor):
            mask = args[3]  # attn_bias of the efficient / cudnn kernels
        row = self._row("sdpa.softmax", "softmax", "dense", name)
        row.values["adds"] += 3 * scores + (scores if mask is not None else 0)
        row.values["specials"] += scores
        row.values["muls"] += 2 * scores  # scale and normalisation
        if self.memory:
            row.values["act_values"] += 2 * scores
        outputs = batch * h_q * s_q * d_v
        # The probabilities are dense and never materialised as a tensor here.
        self._linear_counts(
            "sdpa.av", None, v_, scores * d_v, d_v, s_q * rep, outputs, None, name, scores
        )

    def _rnn_layer(self, func: Any, args: tuple, kwargs: dict, out: Any) -> None:
        """One layer and direction of a CPU ``nn.LSTM`` (oneDNN's fused kernel).

        Per time step and sequence: the gates ``W_ih·x + W_hh·h`` (``numel(W_ih) +
        numel(W_hh)`` MACs, two biases per gate unit), then per hidden unit 3 sigmoids and 2
        tanh (specials), 3 multiplications and 1 addition (``c = f·c + i·g``, ``h = o·tanh(c)``).
        """
        x, w_ih, w_hh = args[0], args[1], args[2]
        has_biases = bool(args[12])
        hidden = int(args[10])
        steps_batch = x.shape[0] * x.shape[1] if x.dim() == 3 else x.shape[0]
        info = self._lookup(x)
        row = self._row("lstm_layer", "linear", self._kind(info))
        v = row.values
        gates = w_ih.shape[0]
        recurrent = steps_batch * w_hh.numel()
        if info is None:
            v["macs"] += steps_batch * w_ih.numel() + recurrent
            self._encoding(row, steps_batch * w_ih.numel() + recurrent)
        else:  # spike input: the input projection is synaptic, the recurrence stays dense
            self._encoding(row, recurrent)
            v["macs"] += recurrent
            row.synops_parts.append(self._cost_total(x, info) * gates)
            row.shift_parts.append(self._shift_adds(x, info, steps_batch * gates))
            self._recipe_parts(row, x, info, steps_batch * w_ih.numel(), 0)
        if has_biases:
            v["bias_adds"] += 2 * steps_batch * gates
        cells = self._row("lstm_cell", "elementwise", "dense")
        cells.values["specials"] += 5 * steps_batch * hidden
        cells.values["muls"] += 3 * steps_batch * hidden
        cells.values["adds"] += steps_batch * hidden
        if self.memory:
            v["weight_values"] += w_ih.numel() + w_hh.numel() + (2 * gates if has_biases else 0)
            self._act_memory(row, x, info)
            v["act_values"] += 3 * steps_batch * hidden  # h, c and the output

    def _norm(self, func: Any, args: tuple, kwargs: dict, out: Any) -> None:
        name = func._overloadpacket.__name__
        x = args[0]
        info = self._lookup(x)
        n = x.numel()
        if name == "native_batch_norm":
            training = bool(args[5])
        elif name == "_native_batch_norm_legit":
            training = bool(args[3] if func._overloadname == "no_stats" else args[5])
        else:
            training = name != "_native_batch_norm_legit_no_training"
        op = {
            "native_layer_norm": "layer_norm",
            "native_group_norm": "group_norm",
        }.get(name, "batch_norm")
        row = self._row(op, "norm", self._kind(info))
        v = row.values
        if op == "batch_norm" and not training:
            v["macs"] += n
        else:
            if op == "layer_norm":
                groups = n // max(math.prod(args[1]), 1)
            elif op == "group_norm":
                groups = int(args[3]) * int(args[6])
            else:
                groups = x.shape[1] if x.dim() > 1 else 1
            v["adds"] += 2 * n
            v["macs"] += 2 * n
            v["muls"] += n
            v["specials"] += groups
        if self.memory:
            self._act_memory(row, x, info)
            v["act_values"] += n
            channels = x.shape[-1] if op == "layer_norm" else (x.shape[1] if x.dim() > 1 else 1)
            v["weight_values"] += 2 * channels

    def _softmax(self, func: Any, args: tuple, kwargs: dict, out: torch.Tensor) -> None:
        x = args[0]
        info = self._lookup(x)
        row = self._row(func._overloadpacket.__name__.lstrip("_"), "softmax", self._kind(info))
        n = x.numel()
        row.values["adds"] += 3 * n
        row.values["specials"] += n
        row.values["muls"] += n
        if self.memory:
            self._act_memory(row, x, info)
            row.values["act_values"] += n

    # ------------------------------------------------------------------ results
    def rows(self) -> list[dict[str, Any]]:
        """One dict per (module, op, category, input kind); tensor counts resolved in one sync."""
        groups = ("synops", "shift_adds", "macs", "spike_macs", "rate_acs")
        tensors: list[torch.Tensor] = []
        where: list[tuple[int, int]] = []  # (row, group) of each tensor part
        numbers: list[list[list[float]]] = []
        empty: list[list[float]] = [[], [], [], [], []]
        for r, row in enumerate(self._rows.values()):
            if not (row.synops_parts or row.shift_parts or row.macs_parts or row.spike_mac_parts
                    or row.rate_parts):  # fmt: skip
                numbers.append(empty)
                continue
            per_group: list[list[float]] = []
            for g, parts in enumerate((row.synops_parts, row.shift_parts, row.macs_parts,
                                       row.spike_mac_parts, row.rate_parts)):  # fmt: skip
                plain: list[float] = []
                for p in parts:
                    if isinstance(p, torch.Tensor):
                        tensors.append(p.reshape(()).double())
                        where.append((r, g))
                    else:
                        plain.append(p)
                per_group.append(plain)
            numbers.append(per_group)
        if tensors:
            device = tensors[0].device
            for (r, g), value in zip(
                where, torch.stack([t.to(device) for t in tensors]).tolist(), strict=True
            ):
                numbers[r][g].append(value)
        result = []
        for (name, op, category, kind), row, sums in zip(
            self._rows, self._rows.values(), numbers, strict=True
        ):
            counts: dict[str, Any] = dict(row.values)
            counts["rate_acs"] = 0.0
            if sums is not empty:
                for column, values in zip(groups, sums, strict=True):
                    total = math.fsum(values)
                    if column == "rate_acs":
                        counts[column] = total
                    else:
                        counts[column] += int(round(total))
            result.append(
                {"name": name, "op": op, "category": category, "input_kind": kind, **counts}
            )
        return result

    def firing(self) -> list[dict[str, Any]]:
        """Firing statistics of each neuron module, from its histogram of spike levels.

        Raises:
            ValueError: a neuron emitted counts outside its declared ``count_min..count_max``.
        """
        result = []
        for name, f in self._firing.items():
            outside = int(f.outside)
            if outside:
                raise ValueError(
                    f"neuron {name!r} ({f.neuron_type}) emitted {outside} counts outside its "
                    f"range count_min..count_max = {f.count_min}..{f.count_max}; its count "
                    "range does not match its output"
                )
            hist = [int(h) for h in f.histogram.tolist()]
            levels = range(f.count_min, f.count_min + len(hist))
            total = sum(hist)
            sum_count = sum(c * h for c, h in zip(levels, hist, strict=True))
            sum_abs = sum(abs(c) * h for c, h in zip(levels, hist, strict=True))
            zero_index = -f.count_min
            fired = total - (hist[zero_index] if 0 <= zero_index < len(hist) else 0)
            level_max = max(-f.count_min, f.count_max, 1)
            result.append(
                {
                    "name": name,
                    "neuron_type": f.neuron_type,
                    "count_min": f.count_min,
                    "count_max": f.count_max,
                    "elements": total,
                    "mean_count": sum_count / total if total else 0.0,
                    "mean_abs_count": sum_abs / total if total else 0.0,
                    "mean_count_per_level": sum_abs / total / level_max if total else 0.0,
                    "fired_fraction": fired / total if total else 0.0,
                    "histogram": hist,
                }
            )
        return result
