"""Fused CPU kernels (numba) for the neurons: the exact lookup of the signed wavelet neurons,
the MSF output and ``last_counts`` (the energy profiler's: :mod:`neurons.energy_kernels`).

The torch cell-table lookup of :mod:`neurons.signed` takes seven aten passes per element, two of
them ``index_select`` gathers (each ~0.9 ns / element on this CPU, more than ``F.gelu`` itself),
so in eager PyTorch it costs 4-5x the ANN activation. This module evaluates the same function in
one pass over the input: per element it finds the element's cell, compares the element with the
cell's breakpoint and reads the output. (``torch.compile`` would fuse it too, but needs a C++
toolchain and a compile per shape; numba compiles these loops once, cached on disk where numba
can write, in memory otherwise: ~6 s the first time, ~0.4 s to load.)

**Cells.** A cell is the set of inputs whose bit patterns share their top ``16 + s`` bits (sign,
exponent, leading mantissa bits): an interval of inputs. ``s >= 0`` is the smallest value that puts
at most one breakpoint in each cell. A two-level table keeps this small: the top 16 bits pick a
block (``blocks``); the next ``s`` bits pick the cell inside it. Only the 16-bit keys that contain
a breakpoint get a block of their own; the others share one block per output value. With
``s = 0`` the cells are indexed by the 16-bit key directly (one load less).

**Exactness.** Per cell ``c`` the table holds its breakpoint ``b'`` (the float64 breakpoint
rounded up to the dtype, as in :mod:`neurons.signed`: for every ``x`` of the dtype
``x >= b' <=> x >= b``) and the outputs below and at-or-above it, ``counts.to(dtype) * gamma``:
``cells[3c : 3c + 3]``. The output is ``cells[3c + 1 + (x >= b'_c)]``, the closed form's value at
every ``x`` of the dtype. NaN gives NaN (every compare with it is false and its cells hold NaN
below), ``+-inf`` give the limits, as in the torch path. The MSF, counts and histogram kernels
do the float operations of their torch expressions in the same order and dtype.

**Threads.** A pass over more than 32768 elements runs in a team of torch's own OpenMP thread
pool (``GOMP_parallel`` of the runtime torch links, found through ``torch._C``), split as torch
splits an elementwise op: at most ``torch.get_num_threads()`` threads, each a contiguous slice.
Right after a torch op the pool's workers are still awake, so they start at once; Python helper
threads, tried before, started too late to share the work. The kernels are called through one
C callback (:mod:`neurons._numba`) with an argument block of addresses, so a pass costs a few
microseconds of Python. Where torch runs another parallel backend, or its runtime has no GNU
entry points, passes run on the calling thread.

:func:`serves` says which tensors the kernels take (plain CPU float32/float64, outside
``torch.compile`` and ``torch.func``); everything else takes the torch path, as does every tensor
when ``NEUROFEAT_KERNELS=torch`` (or ``0``/``off``/``false``/``no``) or numba cannot be imported.
"""

from __future__ import annotations

import ctypes
import functools
import math
import os
import struct
import threading
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from ._grid import round_up_to

__all__ = [
    "KernelTable",
    "build_kernel_table",
    "kernel_lookup",
    "kernels_enabled",
    "serves_step",
    "msf_reconstruct_fused",
    "counts_from_output",
    "wavelet_grad_fused",
    "dense_views",
    "serves",
]

#: Bit width and signed-integer view of the dtypes the kernel handles.
_LAYOUT = {torch.float32: (32, torch.int32), torch.float64: (64, torch.int64)}
_KEY_BITS = 16
_MAX_CELLS = 1 << 21
#: Fewest elements per thread of a multi-threaded pass (torch's ``at::internal::GRAIN_SIZE``).
_GRAIN = 32768


_OFF = ("torch", "0", "off", "false", "no")


def kernels_enabled() -> bool:
    """Whether the fused kernels are used: numba imports and ``NEUROFEAT_KERNELS`` is not
    ``torch`` (or ``0`` / ``off`` / ``false`` / ``no``)."""
    value = os.environ.get("NEUROFEAT_KERNELS")
    if value is not None and value.strip().lower() in _OFF:
        return False
    return _compiled() is not None


def serves(x: torch.Tensor) -> bool:
    """Whether the fused kernels can take ``x``: a plain CPU float32/float64 strided tensor
    with storage, outside ``torch.compile`` tracing and ``torch.func`` transforms (those need
    torch ops), kernels enabled. Everything else takes the torch path."""
    return (
        type(x) is torch.Tensor
        and x.is_cpu  # (x.device.type builds a device object: ~3x slower on the hot path)
        and x.dtype in _LAYOUT
        and x.layout == torch.strided
        and not x.is_neg()
        and not x._is_zerotensor()  # no storage: nothing to read
        and not torch.compiler.is_compiling()
        and not torch._C._functorch.is_functorch_wrapped_tensor(x)
        and kernels_enabled()
    )


@dataclass(frozen=True)
class KernelTable:
    """Two-level lookup table of a piecewise-constant activation for the fused kernel.

    Attributes:
        dtype: ``torch.float32`` or ``torch.float64``.
        sub_bits: ``s``, the bits below the 16-bit key that pick a cell inside a block.
        blocks: ``[65536]`` uint32 numpy array: per 16-bit key (the top 16 bits of the unsigned
            bit pattern) the first cell of its block; ``None`` when ``sub_bits == 0`` and the
            cells are indexed by the key itself.
        cells: ``[3C]`` numpy array (dtype): per cell its breakpoint (``+inf`` if none) and the
            outputs below and at-or-above it.
        breakpoints: ``[K]`` tensor, the breakpoints rounded up to the dtype (increasing).
    """

    dtype: torch.dtype
    sub_bits: int
    blocks: np.ndarray | None
    cells: np.ndarray
    breakpoints: torch.Tensor

    @property
    def num_cells(self) -> int:
        return self.cells.size // 3

    @property
    def kernel(self) -> str:
        """The kernel that evaluates the table."""
        return "lookup_by_key" if self.blocks is None else "lookup"

    def __post_init__(self) -> None:
        width = _LAYOUT[self.dtype][0] if self.dtype in _LAYOUT else None
        cells_ok = width is not None and self.cells.dtype.itemsize * 8 == width
        cells_ok = cells_ok and self.cells.dtype.kind == "f" and self.cells.ndim == 1
        blocks_ok = self.blocks is None or (
            self.blocks.dtype == np.uint32 and self.blocks.shape == (1 << _KEY_BITS,)
        )
        arrays = [a for a in (self.cells, self.blocks) if a is not None]
        if not (cells_ok and blocks_ok and all(a.flags.c_contiguous for a in arrays)):
            raise ValueError(
                "KernelTable needs C-contiguous 1-D cells of its dtype and [65536] uint32 blocks "
                f"(or None); got dtype {self.dtype}, cells {self.cells.dtype}{self.cells.shape}, "
                f"blocks {None if self.blocks is None else (self.blocks.dtype, self.blocks.shape)}"
            )
        if self.blocks is None and self.cells.size != 3 << _KEY_BITS:
            raise ValueError(f"a one-level KernelTable needs 3 * 65536 cells: {self.cells.size}")

    def __getstate__(self) -> dict:
        # Copies and pickles get arrays of their own: the cached addresses must not travel.
        state = dict(self.__dict__)
        state.pop("words", None)
        return state

    @functools.cached_property
    def words(self) -> tuple[int, ...]:
        """The table's arguments of its kernel, as argument words (the addresses of this
        table's own arrays: computed once per object, never copied)."""
        low_bits = _LAYOUT[self.dtype][0] - _KEY_BITS
        cells = (self.cells.ctypes.data, self.cells.size)
        if self.blocks is None:
            return (low_bits, 0, *cells)
        sub = (low_bits - self.sub_bits, 0, (1 << self.sub_bits) - 1, 0)
        return (low_bits, 0, *sub, self.blocks.ctypes.data, self.blocks.size, *cells)


def _split(bits: torch.Tensor, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """int64 bit patterns -> (sign 0/1, magnitude bits), both int64."""
    sign = (bits >> (width - 1)) & 1
    return sign, bits & ((1 << (width - 1)) - 1)


def build_kernel_table(
    boundaries: torch.Tensor, counts: torch.Tensor, gamma: float, dtype: torch.dtype
) -> KernelTable | None:
    """Build the kernel table of ``x -> counts[#{k: b_k <= x}] * gamma`` (see the module doc).

    Args:
        boundaries: ``[K]`` float64 increasing breakpoints (from ``breakpoint_table``).
        counts: ``[K + 1]`` float64 counts left of, between and right of the breakpoints.
        gamma: output step.
        dtype: ``torch.float32`` or ``torch.float64``.

    Returns:
        The table, or ``None`` when it would need more than 2**21 cells (the torch path serves).
    """
    if dtype not in _LAYOUT:
        raise TypeError(f"no kernel table for dtype {dtype}; expected float32 or float64")
    width, int_dtype = _LAYOUT[dtype]
    low_bits = width - _KEY_BITS  # bits below the 16-bit key
    b = round_up_to(boundaries.to(torch.float64), dtype)
    b_sign, b_mag = _split(b.view(int_dtype).to(torch.int64), width)
    for s in range(low_bits + 1):
        prefixes = b_sign << (width - 1 - low_bits + s) | b_mag >> (low_bits - s)
        if torch.unique(prefixes).numel() == b.numel():
            break
    num_keys = 1 << _KEY_BITS

    inf_mag = int(torch.tensor(float("inf"), dtype=dtype).view(int_dtype))
    bd = b.double()
    out_values = counts.to(torch.float64).to(dtype) * gamma

    def cells(sign: torch.Tensor, mag_first: torch.Tensor, cell_bits: int):
        """Per cell (sign, smallest magnitude, width ``2**cell_bits``): thresholds, values."""
        mag_last = torch.clamp(mag_first + ((1 << cell_bits) - 1), max=inf_mag)
        nan = mag_first > inf_mag
        # The cell of +-inf also holds the NaNs with the smallest payloads: threshold +-inf, so
        # inf takes the limit and NaN (for which every compare is false) the NaN below it.
        at_inf = mag_first == inf_mag

        def as_float(mag: torch.Tensor) -> torch.Tensor:
            return torch.clamp(mag, max=inf_mag).to(int_dtype).view(dtype).double()

        lo, hi = as_float(mag_first), as_float(mag_last)
        first, last = torch.where(sign == 1, -hi, lo), torch.where(sign == 1, -lo, hi)
        k_first = torch.searchsorted(bd, first, right=True)
        k_last = torch.searchsorted(bd, last, right=True)
        below, above = out_values[k_first], out_values[k_last]
        below[nan], above[nan] = float("nan"), float("nan")
        inside = (k_last > k_first) & ~nan
        thresholds = torch.full(sign.shape, float("inf"), dtype=dtype)
        thresholds[inside] = b[k_first[inside]]
        below[at_inf] = float("nan")
        thresholds[at_inf] = torch.where(sign[at_inf] == 1, -math.inf, math.inf).to(dtype)
        return thresholds, torch.stack([below, above], dim=-1), k_last - k_first, at_inf

    # Level 1: every 16-bit key as one cell; keys without a breakpoint share a block per value.
    key = torch.arange(num_keys, dtype=torch.int64)
    key_sign = (key >= num_keys // 2).to(torch.int64)  # keys 32768.. are the negative floats
    key_mag = (key % (num_keys // 2)) << low_bits
    _, key_values, key_breaks, key_at_inf = cells(key_sign, key_mag, low_bits)
    split = (key_breaks > 0) | key_at_inf
    const = key_values[:, 0]
    uniq, which = torch.unique(torch.nan_to_num(const, nan=float("inf")), return_inverse=True)
    nan_key = torch.isnan(const)
    which = torch.where(nan_key, uniq.numel(), which)  # one block for the NaN keys
    num_const = uniq.numel() + 1
    sub = 1 << s
    if (num_const + int(split.sum())) * sub > _MAX_CELLS:
        return None
    blocks = which * sub
    split_keys = torch.nonzero(split).flatten()
    blocks[split_keys] = (num_const + torch.arange(split_keys.numel())) * sub

    # Level 2: constant blocks, then one block per key that holds a breakpoint.
    const_values = torch.cat([uniq.to(dtype), torch.tensor([float("nan")], dtype=dtype)])
    thresholds = [torch.full((num_const * sub,), float("inf"), dtype=dtype)]
    values = [const_values.repeat_interleave(sub).repeat_interleave(2)]
    offsets = torch.arange(sub, dtype=torch.int64) << (low_bits - s)
    sub_sign = key_sign[split_keys].repeat_interleave(sub)
    sub_mag = (key_mag[split_keys][:, None] + offsets[None, :]).flatten()
    sub_thr, sub_values, sub_breaks, _ = cells(sub_sign, sub_mag, low_bits - s)
    if bool((sub_breaks > 1).any()):  # cannot happen after the choice of s
        raise AssertionError("a kernel cell holds two breakpoints")
    thresholds.append(sub_thr)
    values.append(sub_values.flatten())
    cells_table = torch.cat([torch.cat(thresholds)[:, None], torch.cat(values).view(-1, 2)], dim=1)
    if s == 0:  # one cell per key: index the cells by the key directly (one load less)
        return KernelTable(dtype, 0, None, cells_table[blocks].flatten().numpy(), b)
    return KernelTable(
        dtype=dtype,
        sub_bits=s,
        blocks=blocks.to(torch.int32).numpy().view(np.uint32),
        cells=cells_table.flatten().numpy(),
        breakpoints=b,
    )


@functools.cache
def _compiled():
    """The numba kernels (module :mod:`neurons._numba`, compiled on first use, cached on disk by
    numba where it can write), or ``None`` if numba cannot be imported (then the torch path
    serves, with a warning)."""
    try:
        from . import _numba
    except ImportError as exc:  # a broken install: numba is a dependency
        warnings.warn(
            f"neurons: numba is not importable ({exc}); the neurons use the slower torch path",
            RuntimeWarning,
            stacklevel=3,
        )
        return None
    return _numba


class _OpenMP(NamedTuple):
    """The GNU OpenMP entry points of the runtime torch's CPU ops run in."""

    parallel: Callable  # GOMP_parallel(fn, data, num_threads, flags): run fn(data) in a team
    thread_num: int  # address of omp_get_thread_num
    num_threads: int  # address of omp_get_num_threads


@functools.cache
def _openmp() -> _OpenMP | None:
    """torch's OpenMP runtime, found through torch's own library (so the passes run in the thread
    pool torch's ops use, whose workers are awake right after each op), or ``None`` when torch
    runs another parallel backend or its runtime has no GNU entry points (then passes run on
    one thread)."""
    info = torch.__config__.parallel_info()
    if "OpenMP" not in info.rpartition("ATen parallel backend:")[2]:
        return None
    try:
        lib = ctypes.CDLL(torch._C.__file__)  # symbol lookup covers its dependencies
        parallel = lib.GOMP_parallel
        thread_num, num_threads = lib.omp_get_thread_num, lib.omp_get_num_threads
    except (OSError, AttributeError):
        return None
    parallel.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint, ctypes.c_uint]
    parallel.restype = None
    address = ctypes.cast(thread_num, ctypes.c_void_p).value
    return _OpenMP(parallel, address, ctypes.cast(num_threads, ctypes.c_void_p).value)


def _threads(n: int) -> int:
    """Threads for a pass over ``n`` elements: as torch splits an elementwise op (at most
    ``torch.get_num_threads()``, at least ``_GRAIN`` elements each); 1 without OpenMP."""
    if n <= _GRAIN or _openmp() is None:
        return 1
    return min(torch.get_num_threads(), -(-n // _GRAIN))


class _Runtime(NamedTuple):
    """What every pass needs, looked up once."""

    kernels: object  # the module neurons._numba
    body: int  # address of the compiled callback
    call: Callable  # calls it on the calling thread
    ids: dict[str, int]  # kernel name -> id


@functools.cache
def _runtime() -> _Runtime:
    kernels = _compiled()
    body = kernels.pass_body()
    ids = {name: k for k, name in enumerate(kernels.KERNELS)}
    return _Runtime(kernels, body.address, body.ctypes, ids)


class _Block(threading.local):
    """Each Python thread's argument block for the passes (reused, so a pass allocates none)."""

    def __init__(self) -> None:
        self.words = (ctypes.c_int64 * 64)()
        self.address = ctypes.addressof(self.words)


_block = _Block()


def _pass(name: str, x: torch.Tensor, *words: int, threads: int | None = None) -> int:
    """Run the kernel ``name`` over the elements of the dense tensor ``x`` (its first argument):
    ``words`` are its other arguments, two words each (see :mod:`neurons._numba`). Large inputs
    run in a team of torch's OpenMP pool, split as torch splits an elementwise op (``threads``
    overrides the count); the GIL is released. Returns the team's size."""
    rt, omp = _runtime(), _openmp()
    n = x.numel()
    if threads is None:
        threads = _threads(n)
    size = rt.kernels.HEADER + 2 + len(words)
    header = (size, 0, 0) if omp is None else (size, omp.thread_num, omp.num_threads)
    block = _block
    struct.pack_into(
        f"{size}q", block.words, 0, *header, rt.ids[name], 8 * x.element_size(), 1,
        x.data_ptr(), n, *words,
    )  # fmt: skip
    if threads > 1:
        omp.parallel(rt.body, block.address, threads, 0)
    else:
        rt.call(block.address)
    return block.words[5]


def _tensor_words(t: torch.Tensor) -> tuple[int, int]:
    """A dense tensor as a kernel argument: (address of its memory block, elements)."""
    return t.data_ptr(), t.numel()


def _float_word(value: float, dtype: torch.dtype) -> int:
    """A Python number as a kernel scalar of ``dtype``: the bit pattern of ``dtype(value)``
    (rounded as torch casts it; beyond the dtype's range: inf)."""
    code = "f" if dtype == torch.float32 else "d"
    try:
        packed = struct.pack(code, value)
    except OverflowError:
        packed = struct.pack(code, math.copysign(math.inf, value))
    return int.from_bytes(packed, "little", signed=True)


def dense_views(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(input, output, 1-D views of both in memory order) for an elementwise kernel.

    A dense tensor in any memory format (NCHW, channels-last, a permuted view) is read where it
    lies and the output gets the same strides, so a channels-last network stays channels-last
    (a ``.contiguous()`` here would copy the input and push every later op to NCHW). Other
    layouts (gaps, overlaps, negative strides) are copied to contiguous first.
    """
    x, out = _dense_pair(x)
    return x, out, x.as_strided((x.numel(),), (1,)), out.as_strided((x.numel(),), (1,))


def _dense(x: torch.Tensor) -> torch.Tensor:
    """``x`` if dense, else a contiguous copy: its elements then fill one block of memory that
    starts at ``data_ptr()`` (all strides that matter are positive). The kernels read memory,
    so no autograd graph is built either way."""
    return x if _is_dense(x) else x.detach().contiguous()


def _dense_pair(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(``_dense(x)``, an empty output with its strides)."""
    x = _dense(x)
    return x, torch.empty_like(x)  # preserve_format: the same strides as a dense x


def _is_dense(x: torch.Tensor) -> bool:
    """Whether ``x``'s elements fill one gap-free block of memory (strides of a permuted
    contiguous tensor; size-1 dimensions may have any stride)."""
    if x.is_contiguous() or x.is_contiguous(memory_format=torch.channels_last):
        return True
    dims = sorted((st, sz) for st, sz in zip(x.stride(), x.size(), strict=True) if sz != 1)
    expected = 1
    for stride, size in dims:
        if stride != expected:
            return False
        expected *= size
    return True


def kernel_lookup(x: torch.Tensor, table: KernelTable) -> torch.Tensor:
    """Evaluate ``table`` at ``x`` (CPU, the table's dtype): ``[*] -> [*]``, in ``x``'s memory
    format when ``x`` is dense (else contiguous).

    Large inputs are split over the threads of torch's OpenMP pool, as torch splits an
    elementwise op.
    """
    if not x.is_cpu or x.dtype != table.dtype or x.layout != torch.strided:
        raise ValueError(
            f"kernel_lookup needs a strided CPU {table.dtype} tensor, got a {x.layout} "
            f"{x.dtype} tensor on {x.device}"
        )
    if _compiled() is None:
        raise RuntimeError("kernel_lookup needs numba, which cannot be imported")
    if x._is_zerotensor():  # no storage to read: materialise it
        x = x.clone()
    if x.is_neg():  # a lazily negated view: its memory holds -x
        x = x.resolve_neg()
    return _lookup_served(x, table)


def _lookup_served(x: torch.Tensor, table: KernelTable) -> torch.Tensor:
    """:func:`kernel_lookup` of an ``x`` that :func:`serves` took, in ``table``'s dtype, without
    checking again (the neurons check once per forward; every call is costly on a cold cache)."""
    x, out = _dense_pair(x)
    if x.numel() == 0:
        return out
    words = _tensor_words(x)  # the bits: the same memory, read as unsigned words
    _pass(table.kernel, x, *words, *table.words, *_tensor_words(out))
    return out


def serves_step(x: torch.Tensor, step: object = 1.0) -> bool:
    """Whether the step-taking kernels (:func:`msf_reconstruct_fused`,
    :func:`counts_from_output`) serve ``x`` with ``step``: :func:`serves` and a number step (a
    tensor step takes the torch path)."""
    return isinstance(step, (int, float, np.floating)) and serves(x)


def msf_reconstruct_fused(x: torch.Tensor, step: float, num_levels: int) -> torch.Tensor:
    """``neurons.functional.msf_reconstruct`` in one pass, bit for bit: ``[*] -> [*]``, in
    ``x``'s memory format when dense (CPU float32/float64; see :func:`serves_step`)."""
    if not serves_step(x, step):
        raise ValueError(
            f"msf_reconstruct_fused needs a plain CPU float32/float64 tensor and a number step, "
            f"got {x.dtype} on {x.device} and {type(step).__name__}"
        )
    return _msf_served(x, step, num_levels)


def _msf_served(x: torch.Tensor, step: float, num_levels: int) -> torch.Tensor:
    """:func:`msf_reconstruct_fused` where ``serves_step(x, step)`` was checked."""
    return _scalar_pass("msf", x, step, num_levels)


def counts_from_output(out: torch.Tensor, step: float) -> torch.Tensor:
    """``torch.round(out / step)`` in one pass, bit for bit (a neuron's ``last_counts`` from its
    output); ``[*] -> [*]`` in ``out``'s memory format. Needs ``serves_step(out, step)``."""
    if not serves_step(out, step):
        raise ValueError("counts_from_output needs a plain CPU float32/float64 tensor and a number")
    return _counts_served(out, step)


def _counts_served(out: torch.Tensor, step: float) -> torch.Tensor:
    """:func:`counts_from_output` where ``serves_step(out, step)`` was checked."""
    return _scalar_pass("counts", out, step)


def _scalar_pass(name: str, x: torch.Tensor, *scalars: float) -> torch.Tensor:
    """The kernel ``name``, ``kernel(x, *scalars, out)``, elementwise: the scalars in ``x``'s
    dtype (as torch casts a Python number; one beyond the dtype's range is inf), the output in
    ``x``'s memory format."""
    x, out = _dense_pair(x)
    if x.numel() == 0:
        return out
    words = [w for v in scalars for w in (_float_word(v, x.dtype), 0)]
    _pass(name, x, *words, *_tensor_words(out))
    return out


def wavelet_grad_fused(
    x: torch.Tensor, grad_output: torch.Tensor, coef: np.ndarray, table: np.ndarray
) -> torch.Tensor:
    """The signed wavelet neurons' straight-through gradient ``grad_output * dZ/dx * inside``
    in one pass (the ``wavelet_grad`` kernel of :mod:`neurons._numba`, whose comment gives the
    layout of ``coef`` and ``table``, both in ``x``'s dtype); ``[*] -> [*]`` in ``x``'s memory
    format. Needs ``serves(x)``; ``grad_output`` is read in ``x``'s layout (copied there if it
    differs)."""
    x, out = _dense_pair(x)
    if x.numel() == 0:
        return out
    if (
        grad_output.dtype != x.dtype
        or grad_output.stride() != x.stride()
        or not serves(grad_output)
    ):
        grad_output = torch.empty_like(x).copy_(grad_output)
    _pass(
        "wavelet_grad", x, *_tensor_words(grad_output), coef.ctypes.data, coef.shape[0],
        table.ctypes.data, table.shape[0], *_tensor_words(out),
    )  # fmt: skip
    return out
