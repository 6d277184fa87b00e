"""The optimised inference path: :func:`optimize` compiles a network with ``torch.compile``.

Inductor (the default backend; it needs the C++ compiler that is on the machine) fuses the
elementwise work around the convolutions and matmuls into generated C++ loops; most of the eager
time outside them is the dense descriptor (bilinear x8 upsampling and the L2 norm over 256
channels at full resolution, about 40 % of SuperEvent's eager forward at 160x240), which it
computes in one pass per output instead of four. Spiking neurons stay the fused numba kernels:
under compilation each calibrated neuron calls its custom operator (:mod:`neurons.ops`), which
the compiler keeps as one opaque call, so the compiled SNN's spike counts are the eager ones.

Compilation happens on the first forward per input shape (minutes on a 2-core CPU for a full
network; see ``benchmarks/README.md``), and inductor keeps its generated code in its on-disk
cache (``TORCHINDUCTOR_CACHE_DIR``, by default under the system temp folder), which a second
process with the same model, shapes and torch reuses.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["optimize"]


def optimize(model: nn.Module, *, dynamic: bool = False) -> nn.Module:
    """``model`` compiled for inference (eval mode): call it like the model, under
    ``torch.no_grad()``.

    The returned module shares ``model``'s parameters and neurons (``last_counts`` of the SNN's
    neurons are those of the last compiled forward). Outputs equal the eager model's within
    float tolerance (inductor reorders float sums); the SNN's spike counts are identical
    (``tests/models/test_optimize.py``; ``benchmarks/fps.py`` checks the full networks).

    Args:
        model: a network (``build_model`` / ``load_model``), or any module.
        dynamic: compile once for all input sizes (``True``) instead of once per size.

    Raises:
        RuntimeError: no C++ compiler for inductor (from torch, on the first forward).
    """
    if not isinstance(model, nn.Module):
        raise TypeError(f"optimize expects a torch.nn.Module, got {type(model).__name__}")
    model.eval()
    return torch.compile(model, dynamic=dynamic)
