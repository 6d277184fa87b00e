"""The numba code of :mod:`neurons.kernels`, imported by it on first use (see its module doc).

Module-level functions, so that numba's on-disk cache finds them again (functions that reached
other compiled functions through a closure missed the cache in every new process); where no
cache location is writable (a read-only install without a home) they compile in memory.

**Kernels.** Each runs over 1-D C-contiguous arrays, called from the pass callback below (on
one thread too).

**Passes.** :func:`pass_body` is a C callback that the calling thread runs alone, or every
thread of a team of torch's OpenMP pool runs (``GOMP_parallel``). It reads an int64 argument
block: ``[length, &omp_get_thread_num, &omp_get_num_threads, kernel id, width, team size]``
(the two addresses 0 outside OpenMP; thread 0 writes the team's size), then two words per
kernel argument: an array's address and length, or a scalar's bit pattern (a float's as the
dtype's bits) and 0. Each thread takes the slice ``[n t / T, n (t + 1) / T)`` of the elementwise
arrays (``T`` the team's actual size) and runs the kernel on it; the histogram kernels write one
row of their own per thread.
"""

from __future__ import annotations

import functools

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

__all__ = ["KERNELS", "HEADER", "pass_body"]

# error_model="numpy": x / 0 gives inf or NaN as in torch, not ZeroDivisionError.
_OPTIONS = {"nogil": True, "boundscheck": False, "error_model": "numpy"}


def _jit(fn):
    try:
        return numba.njit(cache=True, **_OPTIONS)(fn)
    except RuntimeError:  # no writable cache location
        return numba.njit(cache=False, **_OPTIONS)(fn)


# Unsigned arithmetic throughout (bits, shifts, indices): numba then emits no negative-index
# wrap-around, which made a signed version 2-3x slower.
# NaN needs no test: every compare with it is false, and its cells hold NaN below.
@_jit
def lookup(x, bits, key_shift, sub_shift, sub_mask, blocks, cells, out):
    one, three = bits.dtype.type(1), bits.dtype.type(3)
    for i in range(x.shape[0]):
        b = bits[i]
        c = three * (blocks[b >> key_shift] + ((b >> sub_shift) & sub_mask))
        out[i] = cells[c + one + (x[i] >= cells[c])]


@_jit
def lookup_by_key(x, bits, key_shift, cells, out):
    one, three = bits.dtype.type(1), bits.dtype.type(3)
    for i in range(x.shape[0]):
        c = three * (bits[i] >> key_shift)
        out[i] = cells[c + one + (x[i] >= cells[c])]


# The float operations of neurons.functional.msf_reconstruct, in its order and dtype:
# x / step + 0.5, floor, clamp to [0, D] (NaN stays NaN), times step.
@_jit
def msf(x, step, num_levels, out):
    half, zero = x.dtype.type(0.5), x.dtype.type(0.0)
    for i in range(x.shape[0]):
        n = np.floor(x[i] / step + half)
        if n < zero:
            n = zero
        elif n > num_levels:
            n = num_levels
        out[i] = n * step


# last_counts: torch.round(out / step), i.e. the same division and round-half-even.
@_jit
def counts(x, step, out):
    for i in range(x.shape[0]):
        out[i] = np.rint(x[i] / step)


# Elements per level of integer-valued counts; NaN and out-of-range values go to the last bin.
@_jit
def histogram(x, count_min, hist):
    levels = hist.shape[0] - 1
    for i in range(x.shape[0]):
        v = x[i]
        k = levels
        if v >= count_min and v < count_min + levels:  # False for NaN
            k = np.int64(v - count_min)
        hist[k] += 1


# Elements per level of round(x / step), for values that are integer multiples of step: the
# second-to-last bin collects counts outside the range (inf included), the last one the values
# that are not step times an integer (NaN included), i.e. where round(x / step) * step != x.
# In chunks: a branch-free pass (its own function over a slice, with unsigned bins, so that
# LLVM vectorises it) computes each element's bin into a small buffer, then the bins are
# counted into four histograms in turn (the caller adds them), so that neighbours of the same
# level do not form one chain of dependent loads and stores. x * (1 / step) + 1/2, floored, is
# the count exactly for any value on the grid with |count| < 2**21 (relative error <= 3 ulp);
# the grid test is the neuron's own product. (Signed bins and one loop over x[start + j] ran
# 2.2x slower: the binning did not vectorise and every increment tested for a negative index.)
@_jit
def _grid_bins(x, inv, half, low, top, step, outside, off_grid, buf):
    for j in range(x.shape[0]):
        v = x[j]
        q = np.floor(v * inv + half)
        level = np.uint32(np.int32(q - low))
        on_grid = q * step == v  # False for NaN
        in_range = (q >= low) & (q < top)
        buf[j] = (level if in_range else outside) if on_grid else off_grid


@_jit
def grid_histogram(x, step, count_min, hist):
    bins = hist.shape[0] // 4
    levels = bins - 2
    low = x.dtype.type(count_min)
    top = x.dtype.type(count_min + levels)
    inv = x.dtype.type(1.0) / step
    half = x.dtype.type(0.5)
    outside, off_grid = np.uint32(levels), np.uint32(levels + 1)
    h0, h1 = hist[:bins], hist[bins : 2 * bins]
    h2, h3 = hist[2 * bins : 3 * bins], hist[3 * bins :]
    one, two, three, four = np.uint64(1), np.uint64(2), np.uint64(3), np.uint64(4)
    chunk = 4096
    buf = np.empty(chunk, np.uint32)
    n = x.shape[0]
    for start in range(0, n, chunk):
        m = min(chunk, n - start)
        _grid_bins(x[start : start + m], inv, half, low, top, step, outside, off_grid, buf)
        quad = np.uint64(m // 4 * 4)
        for j in range(np.uint64(0), quad, four):
            h0[buf[j]] += 1
            h1[buf[j + one]] += 1
            h2[buf[j + two]] += 1
            h3[buf[j + three]] += 1
        for j in range(quad, np.uint64(m)):
            h0[buf[j]] += 1


# The energy counter's cost map of a 4-D spike tensor: for counts n = round(v / step) (v on the
# grid), per spatial position (h, w) the sum over batch and channels of c(n) = min(|n|, level_max)
# or its popcount (bit-plane convention; SWAR bit counting, which LLVM vectorises). ``x`` is the
# tensor's memory (1-D, dense), ``sizes`` its dimensions in memory order (outermost first),
# ``mult`` the position weight of each (W for h, 1 for w, 0 for batch and channels). Called
# directly (one thread), not as a pass: these tensors feed one layer each.
@_jit
def _cost(v, inv, half, top, popcount):
    n = np.int32(np.floor(v * inv + half))
    mag = min(n if n >= 0 else -n, top)
    if popcount:
        mag = mag - ((mag >> 1) & 0x55555555)
        mag = (mag & 0x33333333) + ((mag >> 2) & 0x33333333)
        mag = ((((mag + (mag >> 4)) & 0x0F0F0F0F) * 0x01010101) >> 24) & 0xFF
    return mag


@_jit
def cost_map(x, sizes, step, level_max, popcount, mult, out):
    inv = x.dtype.type(1.0) / step
    half = x.dtype.type(0.5)
    top = np.int32(level_max)
    m0, m1, m2, m3 = mult[0], mult[1], mult[2], mult[3]
    inner = sizes[3]
    offset = 0
    for a in range(sizes[0]):
        for b in range(sizes[1]):
            for c in range(sizes[2]):
                base = a * m0 + b * m1 + c * m2
                run = x[offset : offset + inner]
                offset += inner
                if m3 == 0:  # the innermost dimension is batch or channels: one position
                    total = np.int64(0)
                    for d in range(inner):
                        total += _cost(run[d], inv, half, top, popcount)
                    out[base] += total
                else:
                    row = out[base : base + inner * m3 : m3]
                    for d in range(inner):
                        row[d] += _cost(run[d], inv, half, top, popcount)


# The straight-through gradient of the signed wavelet neurons (neurons.signed._TableSpike), in
# one pass: gout * dZ/dx where round(Z / gamma) stays inside the unclipped range, else 0.
# ``coef`` (the input's dtype) is ``[x_lo, inv_h, x_cut, w0, c, delta, b0, relu, use_abs, gamma,
# z_lo, z_hi, B, kappa_1..B, mu_1..B, kappa_1/sigma_1..B, 1/sigma_1..B]``. Where ``table`` is not
# empty it holds, per interval [x_lo + k h, x_lo + (k + 1) h], dZ/dx at its two ends as one-sided
# limits (``table[2k]``, ``table[2k + 1]``: so a kink on the grid, SiLU's at 0, stays sharp), and
# inputs in [x_lo, x_cut] (the unclipped range, checked when the table is built) interpolate
# linearly inside their interval: the exact slope needs B exponentials per element, ~6 ns each
# as scalar code here, the table ~1 ns.
# Finite inputs above x_cut are clipped (0). Everything else (|x| < 2**-10, below x_lo, +-inf,
# NaN, or every input where the table is empty) takes the closed form, one form for both:
# Z(x) = w0 x + c sqrt(x^2 + delta) + b0 + relu max(x, 0) + sum_j kappa_j H((u - mu_j) / sigma_j)
# with u = |x| when use_abs (spiking SiLU, Eq. 10) else x (spiking GELU, Eq. 4), H the Mexican
# hat, dZ/dx by the chain rule (d|x|/dx = sign(x)); outside the range the slope times 0 (NaN for
# an inf or NaN slope, as in torch).
@_jit
def _wavelet_slope(v, coef):
    w0, c, delta, b0, relu, use_abs = coef[3], coef[4], coef[5], coef[6], coef[7], coef[8]
    gamma, z_lo, z_hi = coef[9], coef[10], coef[11]
    bases = np.int64(coef[12])
    f = coef.dtype.type
    zero, one, half, three = f(0), f(1), f(0.5), f(3)
    root = np.sqrt(v * v + delta)
    z = w0 * v + c * root + b0
    g = w0 + c * v / root
    if v > zero:
        z += relu * v
        g += relu
    u = v
    sign = one
    if use_abs != zero:
        u = abs(v)
        sign = one if v > zero else (-one if v < zero else zero)
    for j in range(bases):
        kappa, mu = coef[13 + j], coef[13 + bases + j]
        k_over_s, inv_s = coef[13 + 2 * bases + j], coef[13 + 3 * bases + j]
        t = (u - mu) * inv_s
        t2 = t * t
        e = np.exp(-half * t2)
        z += kappa * (one - t2) * e
        g += sign * k_over_s * t * (t2 - three) * e
    q = z / gamma
    inside = one if (q >= z_lo) & (q <= z_hi) else zero
    return g * inside


@_jit
def wavelet_grad(x, gout, coef, table, out):
    x_lo, inv_h, x_cut = coef[0], coef[1], coef[2]
    zero, near_zero = x.dtype.type(0), x.dtype.type(2.0**-10)
    top = table.shape[0] // 2 - 1
    for i in range(x.shape[0]):
        v = x[i]
        # Near 0 (SiLU's kink) v - x_lo rounds onto the grid point: the closed form there.
        if top >= 0 and v >= x_lo and v <= x_cut and abs(v) >= near_zero:
            r = (v - x_lo) * inv_h
            k = min(np.int64(r), top)
            f = r - k
            a, b = table[2 * k], table[2 * k + 1]
            out[i] = gout[i] * (a + f * (b - a))
        elif top >= 0 and v > x_cut and v < np.inf:
            out[i] = gout[i] * zero
        else:
            out[i] = gout[i] * _wavelet_slope(v, coef)


#: The kernels by name; a kernel's id in a parallel pass is its position here.
KERNELS = (
    "lookup",
    "lookup_by_key",
    "msf",
    "counts",
    "histogram",
    "grid_histogram",
    "wavelet_grad",
)
_LOOKUP, _LOOKUP_BY_KEY, _MSF, _COUNTS, _HISTOGRAM, _GRID_HISTOGRAM, _WAVELET_GRAD = range(
    len(KERNELS)
)
#: Words of the argument block before the kernel's arguments.
HEADER = 6


@intrinsic
def _pointer(typingctx, address, like):
    """int64 address -> pointer to elements of ``like``'s type."""
    sig = types.CPointer(like)(address, like)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

    return sig, codegen


@intrinsic
def _call_int(typingctx, address):
    """Call the C function ``int f(void)`` at ``address``."""

    def codegen(context, builder, signature, args):
        fn = ir.FunctionType(ir.IntType(32), [])
        return builder.call(builder.inttoptr(args[0], fn.as_pointer()), [])

    return types.int32(address), codegen


@intrinsic
def _scalar(typingctx, word, like):
    """The scalar of ``like``'s type whose bit pattern is the low bits of the int64 ``word``."""

    def codegen(context, builder, signature, args):
        value = args[0]
        if like.bitwidth < 64:
            value = builder.trunc(value, ir.IntType(like.bitwidth))
        if isinstance(like, types.Float):
            value = builder.bitcast(value, context.get_value_type(like))
        return value

    return like(word, like), codegen


@_jit
def _team(a):
    """(this thread's number, the team's size)."""
    if a[1] == 0:  # one thread, no OpenMP
        return np.int64(0), np.int64(1)
    return np.int64(_call_int(a[1])), np.int64(_call_int(a[2]))


@_jit
def _array(a, k, like):
    """The k-th kernel argument of block ``a``: an array of ``like``'s type."""
    i = HEADER + 2 * k
    return numba.carray(_pointer(a[i], like), a[i + 1])


@_jit
def _value(a, k, like):
    """The k-th kernel argument of block ``a``: a scalar of ``like``'s type."""
    return _scalar(a[HEADER + 2 * k], like)


@_jit
def _part(a, k, like):
    """This thread's slice of the elementwise k-th argument."""
    t, team = _team(a)
    full = _array(a, k, like)
    n = full.shape[0]
    return full[n * t // team : n * (t + 1) // team]


@_jit
def _run(a, f, w):
    """Run block ``a``'s kernel on this thread's part; ``f`` and ``w`` are a float and an
    unsigned word of the input's width (they fix the element types)."""
    kernel = a[3]
    if kernel == _LOOKUP:
        lookup(
            _part(a, 0, f), _part(a, 1, w), _value(a, 2, w), _value(a, 3, w), _value(a, 4, w),
            _array(a, 5, np.uint32(0)), _array(a, 6, f), _part(a, 7, f),
        )  # fmt: skip
    elif kernel == _LOOKUP_BY_KEY:
        lookup_by_key(
            _part(a, 0, f), _part(a, 1, w), _value(a, 2, w), _array(a, 3, f), _part(a, 4, f)
        )
    elif kernel == _MSF:
        msf(_part(a, 0, f), _value(a, 1, f), _value(a, 2, f), _part(a, 3, f))
    elif kernel == _COUNTS:
        counts(_part(a, 0, f), _value(a, 1, f), _part(a, 2, f))
    elif kernel == _HISTOGRAM:  # rows of `bins` counts, one per thread
        t = _team(a)[0]
        rows, bins = _array(a, 2, np.int64(0)), _value(a, 3, np.int64(0))
        histogram(_part(a, 0, f), _value(a, 1, np.float64(0)), rows[t * bins : (t + 1) * bins])
    elif kernel == _GRID_HISTOGRAM:  # the same, with the step first
        t = _team(a)[0]
        rows, bins = _array(a, 3, np.int64(0)), _value(a, 4, np.int64(0))
        grid_histogram(
            _part(a, 0, f), _value(a, 1, f), _value(a, 2, np.float64(0)),
            rows[t * bins : (t + 1) * bins],
        )  # fmt: skip
    elif kernel == _WAVELET_GRAD:
        wavelet_grad(
            _part(a, 0, f), _part(a, 1, f), _array(a, 2, f), _array(a, 3, f), _part(a, 4, f)
        )


def _body(data):
    a = numba.carray(data, numba.carray(data, 1, np.int64)[0], np.int64)
    t, team = _team(a)
    if t == 0:
        a[5] = team
    if a[4] == 32:
        _run(a, np.float32(0), np.uint32(0))
    else:
        _run(a, np.float64(0), np.uint64(0))


@functools.cache
def pass_body():
    """The compiled callback ``void body(int64 *block)`` (compiled, or loaded from numba's
    cache, on first use), as numba's ``CFunc`` (``.address``, ``.ctypes``). Cached here, so the
    compiled code stays referenced for the life of the process."""
    sig = types.void(types.voidptr)
    try:
        return numba.cfunc(sig, cache=True, error_model="numpy")(_body)
    except RuntimeError:  # no writable cache location
        return numba.cfunc(sig, cache=False, error_model="numpy")(_body)
