"""The optimised inference path: :func:`optimize` compiles a network with ``torch.compile``.

What it does, each measured on this project's CPU (``benchmarks/README.md``, "Optimised
inference"):

* **Inductor** (the default backend; it needs the C++ compiler that is on the machine) fuses the
  elementwise work around the convolutions and matmuls (norms, GELU/SiLU, residuals, the heads'
  softmax and pixel shuffle) into generated C++ loops.
* **The neurons stay the fused numba kernels**: under compilation each calibrated neuron calls its
  custom operator (:mod:`neurons.ops`), which the compiler keeps as one opaque call, so the whole
  SNN traces into one graph.
* **Two operators are kept out of inductor** because its code for them was slower: the
  partition attention (``neurofeat::partition_attention``: two batched matmuls around a softmax,
  2-2.4x faster than the CPU flash-attention kernel that inductor's pattern matcher would put
  back) and the dense descriptor (``neurofeat::dense_descriptors``).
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


def optimize(
    model: nn.Module,
    *,
    dynamic: bool = False,
    keep_memory: bool = True,
    backend: str | None = None,
) -> nn.Module:
    """``model`` compiled for inference (eval mode): call it like the model, under
    ``torch.no_grad()``.

    The returned module shares ``model``'s parameters and neurons (``last_counts`` of the SNN's
    neurons are those of the last compiled forward). ANN outputs equal the eager model's within
    float tolerance (inductor reorders float sums). The SNN's neurons compute what they do
    eagerly, but those reordered sums now and then put a neuron's input on the other side of a
    breakpoint, and that one count changes what follows: 0.10-0.20 % of the counts differ on
    the sample (``benchmarks/fps.py`` measures it; ``tests/models/test_optimize.py`` and
    ``tests/neurons/test_compile_ops.py`` check the traced graph and the operators).

    Args:
        model: a network (``build_model`` / ``load_model``), or any module.
        dynamic: compile once for all input sizes (``True``) instead of once per size.
        keep_memory: call :func:`keep_freed_memory` (process-wide; it speeds up eager
            forwards too, 1.4-1.9x, see ``benchmarks/README.md``).
        backend: the ``torch.compile`` backend; default ``NEUROFEAT_COMPILE_BACKEND`` if set,
            else ``"inductor"`` (``"aot_eager"`` traces the same graph and runs it eagerly:
            no speed-up, seconds instead of minutes to compile, for checking a model traces).

    Raises:
        RuntimeError: no C++ compiler for inductor (from torch, on the first forward).
    """
    if not isinstance(model, nn.Module):
        raise TypeError(f"optimize expects a torch.nn.Module, got {type(model).__name__}")
    model.eval()
    if keep_memory:
        keep_freed_memory()
    if backend is None:
        backend = os.environ.get("NEUROFEAT_COMPILE_BACKEND", "inductor")
    return torch.compile(model, dynamic=dynamic, backend=backend)
