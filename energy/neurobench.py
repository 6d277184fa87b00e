"""Run a network with ``neurons`` spiking neurons under NeuroBench's ``Benchmark``.

NeuroBench (2.3) finds a network's spiking layers by type, among the modules it knows
(snnTorch's neurons, ReLU, sigmoid); ``neurons``' multi-level neurons are none of them, so
``ActivationSparsity`` would skip them and ``SynapticOperations`` would see no spike source.
:func:`neurobench_model` wraps a network in NeuroBench's own ``TorchModel`` with the neuron
types registered (``add_activation_module``), and makes the network's output what NeuroBench's
metrics and post-processors take (one tensor):

    from neurobench.benchmarks import Benchmark
    from neurobench.metrics.workload import ActivationSparsity, SynapticOperations

    model = energy.neurobench_model(snn, output="prob")
    results = Benchmark(model, loader, [], [], [[], [SynapticOperations, ActivationSparsity]]).run()

Data come in NeuroBench's layout ``[batch, time, ...]``; a network of one time step (the
E-S2Feat SNN, T = 1) gets ``[batch, ...]`` when ``time`` is 1. What NeuroBench then counts is
its own reading, which ``energy.profile(..., recipe="neurobench")`` reproduces
(``report.neurobench()``, README "Readings"); ``tests/energy/test_neurobench_adapter.py``
checks that the two agree on the E-S2Feat SNN.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from neurons import MSFNode, SignedMSFNode, SpikingGELU, SpikingSiLU

__all__ = ["NEURON_TYPES", "neurobench_model"]

NEURON_TYPES: tuple[type[nn.Module], ...] = (MSFNode, SignedMSFNode, SpikingGELU, SpikingSiLU)
"""The ``neurons`` classes registered as NeuroBench activation modules."""


def neurobench_model(
    net: nn.Module, *, output: str | int | None = None, single_step: bool = True
) -> Any:
    """``net`` as a ``neurobench.models.TorchModel`` with :data:`NEURON_TYPES` registered.

    Args:
        net: the network (in eval mode afterwards, as NeuroBench puts it).
        output: the output NeuroBench sees when ``net`` returns a mapping (a key, e.g. the
            E-S2Feat ``"prob"``) or a sequence (an index); None: the output as it is.
        single_step: squeeze NeuroBench's time axis (``[B, 1, ...] -> [B, ...]``); data with
            more than one step is then refused with a ``ValueError``.

    Raises:
        ImportError: NeuroBench is not installed (``pip install 'neurofeat[dev]'``).
    """
    try:
        from neurobench.models import TorchModel
    except ImportError as err:  # an optional integration
        raise ImportError(
            "neurobench_model needs NeuroBench 2.3: pip install 'neurobench>=2.3,<2.4'"
        ) from err

    class _Model(TorchModel):  # type: ignore[misc, valid-type]
        def __call__(self, batch: torch.Tensor) -> Any:
            if single_step and isinstance(batch, torch.Tensor) and batch.ndim >= 2:
                if batch.shape[1] != 1:
                    raise ValueError(
                        f"neurobench_model(single_step=True): data must be [batch, 1, ...] "
                        f"(one time step), got {tuple(batch.shape)}"
                    )
                batch = batch[:, 0]
            out = self.net(batch)
            if output is None:
                return out
            try:
                return out[output]
            except (KeyError, IndexError, TypeError):
                raise ValueError(
                    f"neurobench_model: the network's output has no {output!r} "
                    f"({type(out).__name__})"
                ) from None

    model = _Model(net)
    for neuron_type in NEURON_TYPES:
        model.add_activation_module(neuron_type)
    return model
