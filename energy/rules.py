"""The rule table: every aten operator the counter knows, declared once.

A :class:`Rule` holds an operator's **cost formula** (pure: shapes and arguments in, counts
out: a :class:`Counts` for the non-linear categories, a :class:`LinearCall` that the counter
bills by its one linear-billing function, or None: free) and its **spike semantics** (a
function of :mod:`energy.semantics`: which outputs are spike tensors and their level range;
None: the output is dense). Rules are keyed by the aten overload packet, as
``torch.utils.flop_counter`` keys its formulas; an in-place or out= variant (``add_``) uses
its operator's rule, and its effect on spike tensors is the rule's ``inplace``. This module is
the only place that names operators. An operator without a rule is reported in
``unknown_ops`` and its outputs are checked by value if a linear operator reads them (the
counter's safety net): "not declared" never means "dense" in silence.

Extend it with :func:`register_rule`::

    energy.register_rule(torch.ops.aten.my_op, cost=lambda func, args, kwargs, out:
                         energy.Counts("my_op", "elementwise", adds=out.numel()),
                         spikes="moves")
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from . import movement as mv
from . import semantics as sem
from .coster import conv_macs

__all__ = [
    "CATEGORIES",
    "COMPUTE_CATEGORIES",
    "Counts",
    "INPLACE",
    "LinearCall",
    "Operand",
    "Rule",
    "SPIKE_SEMANTICS",
    "declared_ops",
    "register_rule",
    "rule_for",
    "unregister_rule",
]

aten = torch.ops.aten
COMPUTE_CATEGORIES = ("linear", "neuron", "norm", "softmax", "elementwise")
CATEGORIES = (*COMPUTE_CATEGORIES, "memory")


@dataclass(frozen=True)
class Counts:
    """What one call of a non-linear operator costs (a row of the report): ``op`` and
    ``category`` name the row; ``macs, adds, muls, specials`` are the operations; ``kind_of``
    is the tensor whose kind (dense / spike range) labels the row; ``reads``, ``weights`` and
    ``writes`` are its memory traffic (activations read, weights read, values written)."""

    op: str
    category: str
    macs: int = 0
    adds: int = 0
    muls: int = 0
    specials: int = 0
    kind_of: Any = None
    reads: tuple[Any, ...] = ()
    weights: tuple[Any, ...] = ()
    writes: int = 0
    bias_of_linear: bool = False  # an add of a Linear's bias: billed on the matmul's row


@dataclass(frozen=True)
class Operand:
    """One input of a linear operator: each element reaches ``fan`` outputs (an int), or the
    conv fan-out of ``geometry`` times ``fan`` (``C_out / G``)."""

    tensor: torch.Tensor | None
    fan: int
    geometry: tuple[Any, ...] | None = None


@dataclass(frozen=True)
class LinearCall:
    """One linear operator call, billed by :meth:`energy.counting.OpCounter.bill_linear`:
    ``macs`` dense MACs (``FlopCounterMode``'s FLOPs / 2), its data ``operands`` (a spike
    operand is billed as synaptic operations instead; where several are spikes, the cheapest),
    ``outputs`` output elements, ``bias_adds`` and ``bias_values``; ``recurrent_macs`` are
    billed as MACs whatever the operands (an LSTM's recurrence); ``labelled`` operands name
    the row's input kind; ``hidden_values`` are operand values that exist only inside a fused
    kernel, ``weights`` the weight tensors that are not operands, ``writes`` the values
    written (default ``outputs``): its memory traffic."""

    op: str
    operands: tuple[Operand, ...]
    macs: int
    outputs: int
    bias_adds: int = 0
    bias_values: int = 0
    recurrent_macs: int = 0
    labelled: int = 2
    hidden_values: int = 0
    name: str | None = None
    weights: tuple[Any, ...] = ()
    writes: int | None = None


CostFn = Callable[[Any, tuple, dict, Any], "Counts | LinearCall | list | None"]
#: What ``spikes=`` takes by name (or a callable of :data:`energy.semantics.Propagation`).
SPIKE_SEMANTICS = ("dense", "moves", "keeps", "repeats")
#: How an in-place variant changes the spike tensors that share its memory.
INPLACE = ("revalidate", "rescale", "copy", "fill", "spikes")


@dataclass(frozen=True)
class Rule:
    """One operator's declaration (module docstring)."""

    cost: CostFn | None = None
    spikes: sem.Propagation | None = None
    inplace: str = "revalidate"
    needs_spike_input: bool = True


_RULES: dict[Any, Rule] = {}
_NAMED = {
    "dense": None,
    "moves": mv.moves("subset"),
    "keeps": mv.moves("keep"),
    "repeats": mv.moves("repeat"),
}


def _packet(op: Any) -> Any:
    if isinstance(op, torch._ops.OpOverload):
        return op.overloadpacket
    if isinstance(op, torch._ops.OpOverloadPacket):
        return op
    raise ValueError(
        f"register_rule: {op!r} is not an aten operator (an OpOverloadPacket such as "
        "torch.ops.aten.add, or an OpOverload such as torch.ops.aten.add.Tensor)"
    )


def register_rule(
    op: Any,
    cost: CostFn | None = None,
    spikes: str | sem.Propagation | None = "dense",
    inplace: str = "revalidate",
) -> None:
    """Declare (or replace) the rule of ``op`` for every later profile.

    Args:
        op: an aten overload packet (``torch.ops.aten.add``) or overload (``...add.Tensor``);
            its in-place / out= variants share it.
        cost: ``cost(func, args, kwargs, out)`` returning a :class:`Counts` (a non-linear
            row), a :class:`LinearCall` (billed as MACs or synaptic operations), a list of
            them, or None (free); None: the operator is free.
        spikes: ``"dense"`` (the output is dense), ``"moves"`` (outputs are input elements:
            a spike input gives a spike output of its range), ``"keeps"`` (a permutation: the
            histogram of counts is kept too), ``"repeats"`` (a uniform repetition), or a
            function ``(func, args, kwargs, out, lookup) -> [(tensor, SpikeInfo)]``.
        inplace: how the in-place variant changes spike tensors sharing its memory: one of
            :data:`INPLACE`.

    Raises:
        ValueError: ``op`` is not an aten operator, or ``spikes`` / ``inplace`` is not one of
            the choices (both named).
    """
    packet = _packet(op)
    if isinstance(spikes, str) or spikes is None:
        key = "dense" if spikes is None else spikes
        if key not in _NAMED:
            raise ValueError(
                f"register_rule({packet}): spikes={spikes!r}; expected one of "
                f"{', '.join(SPIKE_SEMANTICS)} or a function (func, args, kwargs, out, lookup)"
            )
        propagation = _NAMED[key]
    elif callable(spikes):
        propagation = spikes
    else:
        raise ValueError(
            f"register_rule({packet}): spikes={spikes!r}; expected one of "
            f"{', '.join(SPIKE_SEMANTICS)} or a function (func, args, kwargs, out, lookup)"
        )
    if cost is not None and not callable(cost):
        raise ValueError(f"register_rule({packet}): cost={cost!r} is not callable or None")
    if inplace not in INPLACE:
        raise ValueError(
            f"register_rule({packet}): inplace={inplace!r}; expected one of {', '.join(INPLACE)}"
        )
    _RULES[packet] = Rule(cost, propagation, inplace)


def unregister_rule(op: Any) -> None:
    """Remove ``op``'s rule (it becomes unknown: listed in ``unknown_ops``)."""
    _RULES.pop(_packet(op), None)


def rule_for(packet: Any) -> Rule | None:
    """The rule of an overload packet, or of the operator whose in-place / out= variant it is."""
    rule = _RULES.get(packet)
    if rule is None:
        name = packet.__name__
        if name.endswith("_") and not name.startswith("_"):
            base = getattr(aten, name[:-1], None)
            if base is not None:
                rule = _RULES.get(base)
    return rule


def declared_ops() -> list[str]:
    """The names of every operator with a rule."""
    return sorted(p.__name__ for p in _RULES)


def _declare(names: str, cost: CostFn | None, spikes: sem.Propagation | None = None,
             inplace: str = "revalidate", needs_spike_input: bool = True) -> None:  # fmt: skip
    for name in names.split():
        packet = getattr(aten, name, None)
        if packet is not None:
            _RULES[packet] = Rule(cost, spikes, inplace, needs_spike_input)


# --------------------------------------------------------------------------- cost formulas
def _result(out: Any) -> torch.Tensor | None:
    result = out[0] if isinstance(out, (tuple, list)) and out else out
    return result if isinstance(result, torch.Tensor) else None


def _tensors(args: tuple) -> tuple[torch.Tensor, ...]:
    return tuple(a for a in args if isinstance(a, torch.Tensor))


def elementwise(macs: int = 0, adds: int = 0, muls: int = 0, specials: int = 0) -> CostFn:
    """One operation per output element whatever the inputs (``macs, adds, muls, specials``
    per output element)."""

    def cost(func: Any, args: tuple, kwargs: dict, out: Any) -> Counts | None:
        result = _result(out)
        if result is None:
            return None
        n = result.numel()
        name = func._overloadpacket.__name__.rstrip("_")
        bias = name == "add" and len(args) > 1 and isinstance(args[1], torch.Tensor)
        return Counts(name, "elementwise", macs * n, adds * n, muls * n, specials * n,
                      args[0] if args else None, _tensors(args), (), n, bias)  # fmt: skip

    return cost


def reduction(per_in: tuple[int, int, int, int], per_out: tuple[int, int, int, int]) -> CostFn:
    """Reductions: ``(macs, adds, muls, specials)`` per input element and per output element."""

    def cost(func: Any, args: tuple, kwargs: dict, out: Any) -> Counts | None:
        result = _result(out)
        if result is None:
            return None
        first = args[0] if args else None
        n_out = result.numel()
        n_in = first.numel() if isinstance(first, torch.Tensor) else n_out
        ops = [per_in[i] * n_in + per_out[i] * n_out for i in range(4)]
        name = func._overloadpacket.__name__.rstrip("_")
        return Counts(name, "elementwise", *ops, first, _tensors(args), (), n_out)  # type: ignore[misc]

    return cost


def pool(compare: bool) -> CostFn:
    """Max pooling: ``ΠK − 1`` compares per output; average pooling: ``ΠK`` adds and 1 mul."""

    def cost(func: Any, args: tuple, kwargs: dict, out: Any) -> Counts | None:
        result = _result(out)
        kernel = args[1] if len(args) > 1 else kwargs.get("kernel_size")
        taps = math.prod(kernel) if isinstance(kernel, (list, tuple)) else int(kernel)
        n = result.numel()  # type: ignore[union-attr]
        name = func._overloadpacket.__name__
        adds, muls = ((taps - 1) * n, 0) if compare else (taps * n, n)
        return Counts(name, "elementwise", 0, adds, muls, 0, args[0], (args[0],), (), n)

    return cost


def _softmax(func: Any, args: tuple, kwargs: dict, out: Any) -> Counts:
    """Per element 3 adds (max, x − max, sum), 1 exp, 1 mul (normalise)."""
    x = args[0]
    n = x.numel()
    name = func._overloadpacket.__name__.lstrip("_")
    return Counts(name, "softmax", 0, 3 * n, n, n, x, (x,), (), n)


def _norm(func: Any, args: tuple, kwargs: dict, out: Any) -> Counts:
    """Inference BatchNorm: a folded affine (1 MAC per element). LayerNorm, GroupNorm and
    training BatchNorm: per element 2 adds, 2 MACs, 1 mul, plus 1 rsqrt per group."""
    name = func._overloadpacket.__name__
    x = args[0]
    n = x.numel()
    if name == "native_batch_norm":
        training = bool(args[5])
    elif name == "_native_batch_norm_legit":
        training = bool(args[3] if func._overloadname == "no_stats" else args[5])
    else:
        training = name != "_native_batch_norm_legit_no_training"
    op = {"native_layer_norm": "layer_norm", "native_group_norm": "group_norm"}.get(
        name, "batch_norm"
    )
    weights = (args[2], args[3]) if op == "layer_norm" else (args[1], args[2])
    if op == "batch_norm" and not training:
        return Counts(op, "norm", n, kind_of=x, reads=(x,), weights=weights, writes=n)
    if op == "layer_norm":
        groups = n // max(math.prod(args[1]), 1)
    elif op == "group_norm":
        groups = int(args[3]) * int(args[6])
    else:
        groups = x.shape[1] if x.dim() > 1 else 1
    return Counts(op, "norm", 2 * n, 2 * n, n, groups, x, (x,), weights, n)


def _accumulate(func: Any, args: tuple, kwargs: dict, out: Any) -> Counts | None:
    """Scatter-style accumulation: one addition (a multiplication for ``prod``) per source
    element of ``index_add``, ``scatter_add``, ``scatter_reduce``, ``index_put(...,
    accumulate=True)`` and ``scatter(..., reduce=...)``; the plain writes are free."""
    op = func._overloadpacket.__name__.rstrip("_")
    reduce: Any = "sum"
    if op in ("index_put", "_index_put_impl"):
        accumulate = args[3] if len(args) > 3 else kwargs.get("accumulate", False)
        source = args[2] if len(args) > 2 else kwargs.get("values")
        if not accumulate:
            return None
    elif op == "scatter":
        reduce = args[4] if len(args) > 4 else kwargs.get("reduce")
        if reduce is None:
            return None
        source = args[3] if isinstance(args[3], torch.Tensor) else args[2]
    else:  # index_add, scatter_add, scatter_reduce: (self, dim, index, source, ...)
        source = args[3] if len(args) > 3 else kwargs.get("source", kwargs.get("src"))
        reduce = args[4] if op == "scatter_reduce" and len(args) > 4 else "sum"
    n = source.numel() if isinstance(source, torch.Tensor) else 0
    if op == "scatter_reduce" and reduce == "prod":
        return Counts(op, "elementwise", muls=n, kind_of=source)
    return Counts(op, "elementwise", adds=n, kind_of=source)


def _conv(func: Any, args: tuple, kwargs: dict, out: torch.Tensor) -> LinearCall:
    """Dense: ``N·C_out·ΠH_out·(C_in/G)·ΠK`` MACs (transposed: ``N·ΠH_in·C_in·(C_out/G)·ΠK``);
    a spike input costs ``(C_out/G)·Σ_i c(n_i)·F[pos_i]`` with the exact fan-out map ``F``."""
    x, w, bias = args[0], args[1], args[2]
    stride, padding, dilation, transposed = args[3], args[4], args[5], bool(args[6])
    groups = int(args[8])
    dims = w.dim() - 2
    c_out_per_group = w.shape[1] if transposed else w.shape[0] // groups
    geometry = (x.shape[2:], out.shape[2:], w.shape[2:], stride, padding, dilation, transposed)
    n_bias = out.numel() if bias is not None else 0
    return LinearCall(
        f"conv_transpose{dims}d" if transposed else f"conv{dims}d",
        (Operand(x, c_out_per_group, geometry),),
        conv_macs(x.shape, w.shape, out.shape, transposed),
        out.numel(), n_bias, bias.numel() if bias is not None else 0, labelled=1,
        weights=(w,),
    )  # fmt: skip


def _matmul(func: Any, args: tuple, kwargs: dict, out: torch.Tensor) -> LinearCall:
    """``[M,K]@[K,N]``: ``M·K·N`` MACs; a spike left operand ``Σ c(a)·N``, a spike right one
    ``Σ c(b)·M``; ``bmm`` / ``baddbmm`` per batch; ``mv``, ``dot``; a bias per output."""
    name = func._overloadpacket.__name__.rstrip("_")  # addmm_ is addmm in place
    has_bias = name in ("addmm", "baddbmm", "addmv")
    a, b = (args[1], args[2]) if has_bias else (args[0], args[1])
    if name in ("mm", "addmm"):
        batch, m, k, n = 1, a.shape[0], a.shape[1], b.shape[1]
    elif name in ("bmm", "baddbmm"):
        batch, m, k, n = a.shape[0], a.shape[1], a.shape[2], b.shape[2]
    elif name in ("mv", "addmv"):
        batch, m, k, n = 1, a.shape[0], a.shape[1], 1
    else:  # dot
        batch, m, k, n = 1, 1, a.shape[0], 1
    bias = args[0] if has_bias else None
    return LinearCall(
        name, (Operand(a, n), Operand(b, m)), batch * m * k * n, out.numel(),
        out.numel() if has_bias else 0, bias.numel() if has_bias else 0,
    )  # fmt: skip


def _linear(func: Any, args: tuple, kwargs: dict, out: torch.Tensor) -> LinearCall:
    """``linear`` on ``[..., K]``: ``(numel/K)·K·N`` MACs, a bias per output element."""
    x, w = args[0], args[1]
    bias = args[2] if len(args) > 2 else kwargs.get("bias")
    n_out = w.shape[0] if w.dim() == 2 else 1
    tokens = x.numel() // max(x.shape[-1], 1)
    has_bias = isinstance(bias, torch.Tensor)
    return LinearCall(
        "linear", (Operand(x, n_out), Operand(w, tokens)), x.numel() * n_out, out.numel(),
        out.numel() if has_bias else 0, bias.numel() if has_bias else 0,
    )  # fmt: skip


def _trilinear(func: Any, args: tuple, kwargs: dict, out: torch.Tensor) -> LinearCall:
    """``_trilinear`` (``nn.Bilinear``: ``y_k = Σ_ij x1_i W_kij x2_j``): one MAC per term of the
    broadcast product (``B·out·in1·in2``); read as a linear map of the outer product
    ``x1 ⊗ x2`` by the weight, each of that product's elements reaches ``out`` outputs. The
    counter bills the outer product as spikes when both inputs are (its counts multiply)."""
    i1, i2, i3 = args[0], args[1], args[2]
    expand1, expand2, expand3 = args[3], args[4], args[5]
    dims = len(i1.shape) + len(expand1)
    shape = [1] * dims
    for t, expand in ((i1, expand1), (i2, expand2), (i3, expand3)):
        kept = [d for d in range(dims) if d not in expand]
        for d, size in zip(kept, t.shape, strict=True):
            shape[d] = max(shape[d], size)
    terms = math.prod(shape)
    outer = math.prod(s for d, s in enumerate(shape) if not (d in expand1 and d in expand3))
    fan = terms // outer if outer else 0  # outputs per element of x1 ⊗ x2
    return LinearCall("bilinear", (Operand(None, fan, ("outer", i1, i3)),), terms, out.numel(),
                      labelled=1, weights=(i2,))  # fmt: skip


def _rnn_layer(func: Any, args: tuple, kwargs: dict, out: Any) -> list[Any]:
    """One layer and direction of a CPU ``nn.LSTM`` (oneDNN's fused kernel): per time step and
    sequence the gates ``W_ih·x + W_hh·h`` (the input projection synaptic on spike input, the
    recurrence always dense), two biases per gate unit; per hidden unit 3 sigmoids and 2 tanh,
    3 multiplications and 1 addition."""
    x, w_ih, w_hh = args[0], args[1], args[2]
    has_biases = bool(args[12])
    hidden = int(args[10])
    steps_batch = x.shape[0] * x.shape[1] if x.dim() == 3 else x.shape[0]
    gates = w_ih.shape[0]
    call = LinearCall(
        "lstm_layer", (Operand(x, gates),), steps_batch * w_ih.numel(), steps_batch * gates,
        2 * steps_batch * gates if has_biases else 0, 2 * gates if has_biases else 0,
        recurrent_macs=steps_batch * w_hh.numel(), labelled=1, weights=(w_ih, w_hh),
        writes=3 * steps_batch * hidden,  # h, c and the output
    )  # fmt: skip
    cells = Counts("lstm_cell", "elementwise", 0, steps_batch * hidden, 3 * steps_batch * hidden,
                   5 * steps_batch * hidden, None)  # fmt: skip
    return [call, cells]


def _attention(func: Any, args: tuple, kwargs: dict, out: Any) -> list[Any]:
    """Fused attention: ``QK^T`` (``B·H·S_q·S_k·D``) and ``AV`` (``B·H·S_q·S_k·D_v``) as linear
    operators, the softmax between them (3 adds, 1 exp, 1 mul per score, plus 1 mul for the
    scale and 1 add for a mask); the probabilities exist only inside the kernel (dense)."""
    q, k, v = args[0], args[1], args[2]
    batch, h_q, s_q, d = q.shape
    h_kv, s_k, d_v = k.shape[1], k.shape[2], v.shape[3]
    rep = h_q // h_kv
    scores = batch * h_q * s_q * s_k
    mask = kwargs.get("attn_mask")
    if mask is None and len(args) > 3 and isinstance(args[3], torch.Tensor):
        mask = args[3]  # attn_bias of the efficient / cudnn kernels
    qk = LinearCall("sdpa.qk", (Operand(q, s_k), Operand(k, s_q * rep)), scores * d, scores)
    soft = Counts("sdpa.softmax", "softmax", 0, 3 * scores + (scores if mask is not None else 0),
                  2 * scores, scores, None, (), (), 2 * scores)  # fmt: skip
    av = LinearCall("sdpa.av", (Operand(None, d_v), Operand(v, s_q * rep)), scores * d_v,
                    batch * h_q * s_q * d_v, hidden_values=scores)  # fmt: skip
    return [qk, soft, av]


# --------------------------------------------------------------------------- declarations
_ADD, _MUL, _MAC, _SPECIAL = (0, 1, 0, 0), (0, 0, 1, 0), (1, 0, 0, 0), (0, 0, 0, 1)
_ZERO = (0, 0, 0, 0)
_add, _mul, _mac, _special = elementwise(adds=1), elementwise(muls=1), elementwise(1), \
    elementwise(specials=1)  # fmt: skip

# Linear operators.
_declare("convolution _convolution", _conv)
_declare("mm addmm bmm baddbmm mv addmv dot", _matmul)
_declare("linear", _linear)
_declare("_trilinear", _trilinear)
_declare("mkldnn_rnn_layer", _rnn_layer)
_declare(
    "_scaled_dot_product_flash_attention_for_cpu _scaled_dot_product_flash_attention "
    "_scaled_dot_product_efficient_attention _scaled_dot_product_cudnn_attention",
    _attention,
)
# Norms and softmax.
_declare("native_batch_norm _native_batch_norm_legit _native_batch_norm_legit_no_training "
         "native_layer_norm native_group_norm", _norm)  # fmt: skip
_declare("_softmax _log_softmax _safe_softmax", _softmax)

# Elementwise arithmetic, with what each does to spikes.
_declare("add sub rsub", _add, sem.shifted_or_summed)
_declare("neg", _add, sem.negated)
_declare("abs", _add, sem.absolute)
_declare("sign sgn", _add, sem.signum)
_declare("relu clamp clamp_min clamp_max hardtanh threshold", _add, sem.clamped)
_declare("maximum minimum fmax fmin", _add, sem.extremum)
_declare("where", _add, mv.selected)
_declare("masked_fill", _add, sem.filled)
_declare("gt ge lt le eq ne logical_not logical_and logical_or logical_xor", _add, sem.compared)
_declare("floor ceil round trunc", _add, sem.rounded)
_declare(
    "frac bitwise_not bitwise_and bitwise_or bitwise_xor isnan isinf isfinite nan_to_num "
    "heaviside copysign relu6",
    _add,
)
_declare("mul div", _mul, sem.product, inplace="rescale")
_declare("square leaky_relu _prelu_kernel floor_divide remainder fmod xlogy", _mul)
_declare("addcmul addcdiv", _mac)
_declare("lerp", elementwise(macs=1, adds=1))
_declare(
    "exp exp2 expm1 log log2 log10 log1p sqrt rsqrt reciprocal sigmoid tanh erf erfc gelu silu "
    "mish softplus elu selu celu hardswish hardsigmoid pow sin cos tan atan atan2 asin acos "
    "sinh cosh asinh acosh atanh erfinv logit log_sigmoid_forward glu",
    _special,
)
_declare("upsample_linear1d", elementwise(macs=1, adds=1))
_declare("upsample_bilinear2d _upsample_bilinear2d_aa", elementwise(macs=3, adds=3))
_declare("upsample_trilinear3d", elementwise(macs=7, adds=7))
_declare("upsample_bicubic2d", elementwise(macs=20))

# Reductions.
_declare("sum cumsum", reduction(_ADD, _ZERO), sem.summed)
_declare("amax amin aminmax", reduction(_ADD, _ZERO), mv.moves("subset"))
_declare("logsumexp argmax argmin any all count_nonzero", reduction(_ADD, _ZERO))
_declare("mean", reduction(_ADD, _MUL))
_declare("prod", reduction(_MUL, _ZERO))
_declare("linalg_vector_norm norm", reduction(_MAC, _SPECIAL))
_declare("var var_mean", reduction((1, 2, 0, 0), _MUL))
_declare("std std_mean", reduction((1, 2, 0, 0), (0, 0, 1, 1)))
_declare("_adaptive_avg_pool2d _adaptive_avg_pool3d", reduction(_ADD, _MUL))
_declare("adaptive_max_pool1d adaptive_max_pool2d adaptive_max_pool3d", reduction(_ADD, _ZERO),
         mv.moves("subset"))  # fmt: skip


def _max_or_extremum(func: Any, args: tuple, kwargs: dict, out: Any, lookup: sem.Lookup):
    """``max`` / ``min``: of two tensors elementwise (``max.other``), else a reduction that
    selects elements."""
    if len(args) > 1 and isinstance(args[1], torch.Tensor):
        return sem.extremum(func, args, kwargs, out, lookup)
    return mv.moves("subset")(func, args, kwargs, out, lookup)


_declare("max min", reduction(_ADD, _ZERO), _max_or_extremum)
# Pooling.
_declare("max_pool1d max_pool2d max_pool3d max_pool2d_with_indices max_pool3d_with_indices",
         pool(compare=True), mv.moves("subset"))  # fmt: skip
_declare("avg_pool1d avg_pool2d avg_pool3d", pool(compare=False))
# Accumulating writes.
_declare("index_add scatter_add scatter_reduce index_put _index_put_impl scatter", _accumulate)

# Data movement: free, and spikes stay spikes.
_declare(
    "view _unsafe_view reshape _reshape_alias permute transpose t squeeze unsqueeze flatten "
    "unflatten clone contiguous detach alias pixel_shuffle pixel_unshuffle channel_shuffle "
    "native_channel_shuffle roll flip movedim lift lift_fresh lift_fresh_copy",
    None,
    mv.moves("keep"),
)
_declare("copy", None, mv.moves("keep"), inplace="copy")
_declare("_to_copy to _copy_from _copy_from_and_resize", None, sem.converted, inplace="copy")
_declare("expand expand_as repeat", None, mv.moves("repeat"))
_declare(
    "upsample_nearest1d upsample_nearest2d upsample_nearest3d _upsample_nearest_exact1d "
    "_upsample_nearest_exact2d _upsample_nearest_exact3d",
    None,
    mv.moves("nearest"),
)
_declare("cat", None, mv.concatenated)
_declare("stack hstack vstack", None, mv.moves("gather", mixing=True))
_declare("constant_pad_nd", None, mv.padded)
_declare(
    "slice select narrow split split_with_sizes unbind chunk unsafe_split "
    "unsafe_split_with_sizes unsafe_chunk tensor_split index index_select gather take "
    "take_along_dim _unsafe_index reflection_pad1d reflection_pad2d reflection_pad3d "
    "replication_pad1d replication_pad2d replication_pad3d _pad_circular pad unfold im2col "
    "diagonal tril triu as_strided repeat_interleave tile",
    None,
    mv.moves("subset"),
)
_declare("native_dropout", None, sem.dropped)
_declare("bernoulli", None, sem.bernoulli, inplace="spikes", needs_spike_input=False)
_declare("fill zero", None, None, inplace="fill")
_declare("empty empty_like empty_strided new_empty new_empty_strided", None, None,
         needs_spike_input=False)  # fmt: skip
# Free, and their outputs are dense (values that do not come from the input's elements).
_declare(
    "index_copy index_fill masked_scatter select_scatter slice_scatter diagonal_scatter "
    "as_strided_scatter diag_embed embedding set resize resize_as zeros zeros_like new_zeros "
    "ones ones_like new_ones full full_like new_full arange linspace logspace eye scalar_tensor "
    "_efficientzerotensor rand rand_like randn randn_like randint randint_like randperm uniform "
    "normal dropout _local_scalar_dense item sym_size sym_stride sym_numel sym_storage_offset "
    "is_nonzero _assert_async _assert_scalar _functional_assert_async _assert_tensor_metadata "
    "record_stream _has_compatible_shallow_copy_type",
    None,
)
#: The linear calls (``LinearCall.op``) that SpikingJelly 2.0's ``MACCounter`` /
#: ``SynOpCounter`` have rules for (the ``spikingjelly`` reading, :mod:`energy.readings`).
SPIKINGJELLY_COUNTED = frozenset(
    "mm addmm bmm baddbmm conv1d conv2d conv3d conv_transpose1d conv_transpose2d "
    "conv_transpose3d".split()
)
#: Factories of uninitialised buffers: spike tensors copied into one make it a spike tensor.
BUFFERS = frozenset(
    getattr(aten, n) for n in "empty empty_like empty_strided new_empty new_empty_strided".split()
)
