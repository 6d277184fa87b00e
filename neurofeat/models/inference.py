"""The optimised inference path: :func:`optimize` compiles a network with ``torch.compile``.

What it does, each measured on this project's CPU (``benchmarks/README.md``, "Optimised
inference"):

* **Inductor** (the default backend; it needs the C++ compiler that is on the machine) fuses the
  elementwise work around the convolutions and matmuls (GELU/SiLU, residuals, the heads'
  softmax and pixel shuffle; the norms too with ``exact=False``) into generated C++ loops.
* **The neurons stay the fused numba kernels**: under compilation each calibrated neuron calls its
  custom operator (:mod:`neurons.ops`), which the compiler keeps as one opaque call, so the whole
  SNN traces into one graph.
* **Exact by default** (``exact=True``, with the inductor backend): the compiled model computes
  the eager model's values bit for bit wherever no activation is recomputed in inductor's own
  code (and but for the dense descriptors, within 2e-7, below), so the SNN's spike counts are
  the eager ones (on the sample, 0 of 8.16 M differ at
  160x240 and 0 of 65.3 M at 480x640; with ``exact=False`` 7,880 and 132,184 did on one
  thread: one count moved across a breakpoint changes what follows). Three things make it so:
  LayerNorm and BatchNorm keep their eager kernels (inductor's decompositions sum in another
  order); every 2-D convolution runs channels-last (mkldnn's sums depend on the input's memory
  format, and inductor picks its own layouts for intermediate tensors: this project's networks
  run every convolution channels-last eagerly, and inductor's layout optimisation, which its
  CPU heuristics already choose for graphs with convolutions, is forced on); the partition
  attention is the eager model's own code as one opaque operator,
  ``neurofeat::partition_attention`` (two batched matmuls around a softmax, which inductor
  would otherwise fuse its own way). Not covered by
  construction: the ANN's GELU and SiLU, and in a spike-driven SNN (``sites="all"``) the
  softmax and sigmoid in front of its attention and semantic neurons, which inductor computes
  its own way (within float tolerance; such an SNN's counts can then differ).
* **``exact=False``** lets inductor decompose the norms and choose layouts; in the runs of
  ``benchmarks/README.md`` it was not faster.
* **The dense descriptor is one fused pass** (``neurofeat::dense_descriptors``, opaque to
  inductor, whose own fused loop for it was 8-12x slower than interpolate + norm + division):
  :mod:`~neurofeat.models.descriptor_kernel` blends, normalises and writes each
  full-resolution vector once, 1.4-2.5x faster than those torch ops (within 2e-7 of them).
* **Freed memory is kept** (:func:`keep_freed_memory`, process-wide), so the large activations
  are not page-faulted in afresh at every forward; this alone makes eager forwards 1.6-1.7x
  faster at 160x240.

Compilation happens on the first forward per input shape (one to two minutes per network on
this 2-core CPU), and inductor keeps its generated code in its on-disk cache
(``TORCHINDUCTOR_CACHE_DIR``, by default under the system temp folder), which a later process
with the same model, shapes, thread count and torch reuses. Inductor fixes the thread count
of its loops when it compiles: set ``torch.set_num_threads`` before the first forward.
"""

from __future__ import annotations

import ctypes
import functools
import os

import torch
from torch import nn

__all__ = ["keep_freed_memory", "optimize"]


def keep_freed_memory() -> bool:
    """Have glibc's allocator serve every block from the process heap and keep freed memory
    there (``mallopt(M_MMAP_MAX, 0)``, ``mallopt(M_TRIM_THRESHOLD, 2**31 - 1)``), for the rest
    of the process. By default each block above 32 MB (a dense descriptor map is 39 MB at
    160x240, 315 MB at 480x640) is a fresh ``mmap`` whose pages fault in one by one at every
    forward: ``torch.empty(1, 256, 160, 240).fill_(1)`` took 46.5 ms here, 7.2 ms with this.
    The price: the process keeps its peak memory instead of returning it. Returns whether the
    allocator took the settings (``False`` off glibc)."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_max = -1, -4
    return bool(mallopt(m_mmap_max, 0)) and bool(mallopt(m_trim_threshold, 2**31 - 1))


#: Operators that the exact compile leaves to their eager kernels: inductor's own code for them
#: sums in another order (last bits differ), which now and then moves a neuron's input across a
#: breakpoint. Their neighbours are convolutions, matmuls and the opaque neurons, so little
#: fusion is lost.
_EAGER_KERNELS = (
    "native_layer_norm",
    "native_batch_norm",
    "_native_batch_norm_legit",
    "_native_batch_norm_legit_no_training",
)


def _register_eager_fallbacks(table: dict) -> None:
    """Give inductor a fallback lowering (a call of the eager kernel) for each operator that
    ``table`` leaves undecomposed. Inductor would make the same fallback itself at lowering
    time, but where the environment variable ``CI`` is set (GitHub Actions and most CI
    services set it) it raises instead, to catch its own missing decompositions. Registering
    the lowering once is process-wide and changes no other compile: the default table
    decomposes these operators before lowering, so they never reach it."""
    from torch._inductor.lowering import (
        get_layout_constraint_tag,
        lowerings,
        make_fallback,
        tag_to_layout_constraint,
    )

    for op in _table_exclusions(table):
        if op in lowerings:
            continue
        constraint = tag_to_layout_constraint(get_layout_constraint_tag(op, with_default=True))
        make_fallback(op, layout_constraint=constraint, warn=False, get_decomp_fn=lambda: table)


def _table_exclusions(table: dict) -> list:
    """The functional overloads of :data:`_EAGER_KERNELS` that ``table`` does not decompose
    (the ``out=`` forms never reach inductor's lowering)."""
    ops = []
    for name in _EAGER_KERNELS:
        packet = getattr(torch.ops.aten, name)
        ops += [getattr(packet, o) for o in packet.overloads() if not o.endswith("out")]
    return [op for op in ops if op not in table]


def _exact_table() -> dict:
    """Inductor's decomposition table less :data:`_EAGER_KERNELS`, built (and its fallbacks
    registered) once per process and inductor setting that the table depends on."""
    from torch._inductor import config

    return _exact_table_for(config.fallback_random, config.fallback_embedding_bag_byte_unpack)


@functools.cache
def _exact_table_for(fallback_random: bool, fallback_embedding_bag: bool) -> dict:
    """The table for these two inductor settings (the arguments are the cache key:
    ``select_decomp_table`` reads the settings themselves)."""
    from torch._inductor.decomposition import select_decomp_table

    table = {
        op: fn
        for op, fn in select_decomp_table().items()
        if getattr(op, "_overloadpacket", None) is None
        or op._overloadpacket.__name__ not in _EAGER_KERNELS
    }
    _register_eager_fallbacks(table)
    return table


def _exact_inductor(gm: torch.fx.GraphModule, example_inputs: list) -> object:
    """Inductor with the eager values: the norms keep their eager kernels (not decomposed, so
    inductor calls them), and every 2-D convolution runs channels-last, as this project's
    networks run them eagerly (mkldnn's sums depend on the input's memory format)."""
    from torch._inductor.compile_fx import compile_fx

    table = _exact_table()
    # Forced, not left to inductor's heuristics (which pick it on CPU graphs with convolutions
    # today); the patch also keeps these graphs' cache keys apart from default compiles'.
    patches = {"layout_optimization": True, "force_layout_optimization": True}
    return compile_fx(gm, example_inputs, decompositions=table, config_patches=patches)


def optimize(
    model: nn.Module,
    *,
    exact: bool = True,
    dynamic: bool = False,
    keep_memory: bool = True,
    backend: str | None = None,
) -> nn.Module:
    """``model`` compiled for inference (eval mode): call it like the model, under
    ``torch.no_grad()``.

    The returned module shares ``model``'s parameters and neurons (``last_counts`` of the SNN's
    neurons are those of the last compiled forward). With ``exact`` (the default) and inductor,
    the SNN's spike counts (paper conversion) equal the eager model's bit for bit and its
    outputs agree within 2e-7 (the heads' sigmoid and softmax are inductor's code, the dense
    descriptors one fused pass), the ANN's within float tolerance (its GELU / SiLU are
    inductor's code too); see the module
    docstring for how and what is not covered, and ``benchmarks/fps.py`` /
    ``tests/models/test_optimize.py`` for the checks. The guarantee holds for networks whose
    eager convolutions read channels-last tensors, as this project's do; another model's NCHW
    convolutions run channels-last when compiled, within float tolerance of eager. Other
    backends compile as they do.

    Args:
        model: a network (``build_model`` / ``load_model``), or any module.
        exact: keep the eager values (above); ``False``: inductor's own norms and layouts,
            0.10-0.20 % of the SNN's counts differing from eager on the sample at 160x240 and
            480x640 (2.8 % at 40x80).
        dynamic: compile once for all input sizes (``True``) instead of once per size.
        keep_memory: call :func:`keep_freed_memory` (process-wide; it speeds up eager
            forwards too, 1.4-1.9x, see ``benchmarks/README.md``).
        backend: the ``torch.compile`` backend; default ``NEUROFEAT_COMPILE_BACKEND`` if set,
            else ``"inductor"`` (``"aot_eager"`` traces the same graph and runs it eagerly:
            no speed-up, seconds instead of minutes to compile, for checking a model traces).

    Raises:
        TypeError: ``model`` is not an ``nn.Module``.
        RuntimeError: no C++ compiler for inductor (from torch, on the first forward).
    """
    if not isinstance(model, nn.Module):
        raise TypeError(f"optimize expects a torch.nn.Module, got {type(model).__name__}")
    model.eval()
    if keep_memory:
        keep_freed_memory()
    if backend is None:
        backend = os.environ.get("NEUROFEAT_COMPILE_BACKEND", "inductor")
    if backend == "inductor" and exact:
        backend = _exact_inductor
    return torch.compile(model, dynamic=dynamic, backend=backend)
