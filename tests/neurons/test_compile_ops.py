"""The neurons under torch.compile: their custom operators stay in the graph, outputs and spike
counts equal the eager ones (issue 15)."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

import neurons
from neurons.ops import _NODES, op_key


def _net(seed: int = 0) -> nn.Sequential:
    torch.manual_seed(seed)
    net = nn.Sequential(
        nn.Conv2d(3, 8, 3, padding=1),
        neurons.SpikingGELU(y_max=2.0),
        nn.Conv2d(8, 8, 1),
        neurons.SpikingSiLU(x_max=3.0),
        nn.Conv2d(8, 8, 3, padding=1),
        neurons.MSFNode(D=8, x_max=1.5),
        nn.Conv2d(8, 4, 1),
        neurons.SignedMSFNode(D=4, x_max=1.0),
    )
    return net.eval()


def _nodes(net: nn.Module) -> list[neurons.MultiLevelNode]:
    return [m for m in net.modules() if isinstance(m, neurons.MultiLevelNode)]


def _reset(net: nn.Module) -> None:
    for node in _nodes(net):
        node.reset()


def _recording_backend(graphs: list[torch.fx.GraphModule]):
    def backend(gm: torch.fx.GraphModule, example_inputs):  # a real torch.compile backend
        graphs.append(gm)
        return gm.forward

    return backend


def test_compiled_graph_calls_the_neuron_operators() -> None:
    torch._dynamo.reset()
    net = _net()
    graphs: list[torch.fx.GraphModule] = []
    compiled = torch.compile(net, backend=_recording_backend(graphs), fullgraph=True)
    x = torch.randn(2, 3, 16, 16)
    with torch.no_grad():
        _reset(net)
        compiled(x)
    assert len(graphs) == 1
    targets = [str(n.target) for n in graphs[0].graph.nodes if n.op == "call_function"]
    assert targets.count("neurons.table_spike") == 2  # spiking GELU and SiLU
    assert targets.count("neurons.msf_spike") == 2  # MSF and signed MSF


def test_inductor_output_and_counts_equal_eager() -> None:
    torch._dynamo.reset()
    net = _net(1)
    x = torch.randn(2, 3, 16, 16) * 2
    with torch.no_grad():
        _reset(net)
        want = net(x)
        want_counts = [n.last_counts.clone() for n in _nodes(net)]
        compiled = torch.compile(net)
        _reset(net)
        got = compiled(x)
        got_counts = [n.last_counts for n in _nodes(net)]
    for node, a, b in zip(_nodes(net), want_counts, got_counts, strict=True):
        assert torch.equal(a, b), node
        assert a.abs().sum() > 0, node  # the comparison is not between silent neurons
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


def test_a_carried_membrane_state_takes_the_traced_dynamics() -> None:
    # A second step without reset charges on the first step's membrane: the operator (which
    # assumes a fresh state) must not be used, and the result equals eager's second step.
    torch._dynamo.reset()
    node = neurons.MSFNode(D=4, x_max=1.0)
    x = torch.rand(64) * 0.6
    with torch.no_grad():
        node.reset()
        eager = [node(x).clone(), node(x).clone()]
        node.reset()
        compiled = torch.compile(node, backend="aot_eager")
        got = [compiled(x).clone(), compiled(x).clone()]
    assert torch.equal(got[0], eager[0]) and torch.equal(got[1], eager[1])
    assert not torch.equal(eager[0], eager[1])  # the second step really differs


def test_operator_keys_follow_copies() -> None:
    node = neurons.SpikingGELU(y_max=2.0)
    twin = copy.deepcopy(node)
    assert op_key(twin) != op_key(node)
    assert _NODES[op_key(twin)] is twin and _NODES[op_key(node)] is node
    x = torch.linspace(-3, 3, 101)
    assert torch.equal(torch.ops.neurons.table_spike(x, op_key(node)), node(x))


def test_operator_of_a_dead_neuron_says_so() -> None:
    node = neurons.SpikingSiLU(x_max=2.0)
    key = op_key(node)
    del node
    import gc

    gc.collect()
    with pytest.raises(RuntimeError, match="compile the model again"):
        torch.ops.neurons.table_spike(torch.zeros(3), key)


def test_operator_layout_matches_its_fake() -> None:
    node = neurons.SpikingGELU(y_max=2.0)
    x = torch.randn(1, 4, 6, 6).to(memory_format=torch.channels_last)
    gapped = torch.randn(4, 12)[:, ::2]  # not dense: the kernel copies it first
    for t in (x, gapped):
        out = torch.ops.neurons.table_spike(t, op_key(node))
        assert out.stride() == torch.empty_like(t).stride()
        assert torch.equal(out, node(t.contiguous()).reshape(t.shape))
        msf = torch.ops.neurons.msf_spike(t, 0.25, 4, True)
        assert msf.stride() == torch.empty_like(t).stride()
        torch.library.opcheck(torch.ops.neurons.msf_spike.default, (t, 0.25, 4, True))
