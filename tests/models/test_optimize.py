"""The optimised inference path (issue 15): the full networks trace into one graph that keeps
the neuron operators, with the eager outputs and spike counts. The exact inductor compile is
tested on a MaxViT stage and a conv block below (a full-network inductor compile takes about a
minute here, so benchmarks/fps.py checks the networks on the sample, at every size it times)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

import neurons
from neurofeat.input.sample import load_sample
from neurofeat.models import build_model, load_model, optimize
from neurofeat.models.fpn import BaseConv
from neurofeat.models.maxvit import MaxViTBackbone, MaxViTConfig


def _graphs_backend(graphs: list):
    def backend(gm, example_inputs):
        graphs.append(gm)
        from torch._dynamo.backends.debugging import aot_eager

        return aot_eager(gm, example_inputs)  # the aten graph inductor would get, run eagerly

    return backend


def test_snn_on_the_sample_traces_whole_with_eager_counts() -> None:
    torch._dynamo.reset()
    rec = load_sample()
    x = torch.from_numpy(rec.surface(rec.reference_times(1)[0], (40, 80)))[None]
    model = load_model("snn", recording=rec, resolution=(40, 80), calibration_samples=2).model
    nodes = {n: m for n, m in model.named_modules() if isinstance(m, neurons.MultiLevelNode)}
    with torch.no_grad():
        want = model(x).to_dict()
        want_counts = {n: m.last_counts.clone() for n, m in nodes.items()}
        graphs: list = []
        compiled = torch.compile(model, backend=_graphs_backend(graphs), fullgraph=True)
        got = compiled(x).to_dict()
    assert len(graphs) == 1
    calls = [str(n.target) for n in graphs[0].graph.nodes if n.op == "call_function"]
    table = sum(isinstance(m, neurons.SpikingGELU | neurons.SpikingSiLU) for m in nodes.values())
    assert calls.count("neurons.table_spike") == table > 0
    assert calls.count("neurons.msf_spike") == len(nodes) - table > 0
    for n, m in nodes.items():
        assert torch.equal(m.last_counts, want_counts[n]), n
    for key in want:
        torch.testing.assert_close(got[key], want[key], rtol=1e-5, atol=1e-6)


def test_optimize_and_build_model_compile_share_the_model(monkeypatch) -> None:
    # Not the process-wide allocator setting in the test process (its own test is below).
    monkeypatch.setattr("neurofeat.models.inference.keep_freed_memory", lambda: True)
    model = build_model("superevent")
    compiled = optimize(model)
    assert isinstance(compiled, torch._dynamo.eval_frame.OptimizedModule)
    assert compiled._orig_mod is model and not model.training
    built = build_model("ann", compile=True)
    assert isinstance(built, torch._dynamo.eval_frame.OptimizedModule)
    ref = build_model("ann")
    for (name, a), (_, b) in zip(
        built._orig_mod.state_dict().items(), ref.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name


_FAULTS = """
import resource, sys, torch
from neurofeat.models.inference import keep_freed_memory
if sys.argv[1] == "keep":
    assert keep_freed_memory()
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):  # 39 MB, a dense descriptor map at 160x240; the heap settles
    torch.empty(1, 256, 160, 240).fill_(1.0)
before = faults()
for _ in range(10):
    torch.empty(1, 256, 160, 240).fill_(1.0)
print(faults() - before)
"""


def test_keep_freed_memory_stops_the_page_faults_of_large_activations() -> None:
    import subprocess
    import sys

    def faults(mode: str) -> int:
        run = subprocess.run([sys.executable, "-c", _FAULTS, mode], capture_output=True,
                             text=True, check=True, timeout=120)  # fmt: skip
        return int(run.stdout.split()[-1])

    fresh, kept = faults("default"), faults("keep")
    # Each fresh 39 MB block faults in page by page (9,600 faults with 4 KiB pages, 20 with
    # transparent huge pages); kept blocks are reused without faults (once in a while a small
    # allocation splits the free block and the heap grows by one more).
    assert fresh >= 10 * 19
    assert kept <= fresh / 4


class _StageAndConv(nn.Module):
    """The project's pieces whose compiled sums differ from eager ones unless ``exact``: a
    stride-2 conv on an NCHW input, LayerNorms, the partition attention, a conv + BatchNorm +
    SiLU."""

    def __init__(self) -> None:
        super().__init__()
        config = MaxViTConfig(stage_channels=(16,))
        self.backbone = MaxViTBackbone(config)
        self.head = BaseConv(16, 16, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.backbone(x)[-1])


def test_exact_compile_gives_the_eager_bits_and_counts(monkeypatch) -> None:
    monkeypatch.setattr("neurofeat.models.inference.keep_freed_memory", lambda: True)
    # Where CI is set (as on GitHub Actions), inductor raises on an implicit fallback for an
    # operator it could decompose; the exact compile must register its fallbacks itself
    # (caches off: a warm on-disk cache would skip the lowering that raises).
    # (The config's own patch: monkeypatch cannot restore a torch config attribute.)
    monkeypatch.setenv("CI", "1")
    torch._dynamo.reset()
    torch.manual_seed(0)
    ann = _StageAndConv().eval()
    for module in ann.modules():  # trained-looking norms, not the identity at initialisation
        if isinstance(module, nn.BatchNorm2d | nn.LayerNorm):
            nn.init.normal_(module.weight, 1.0, 0.3)
            nn.init.normal_(module.bias, 0.0, 0.3)
        if isinstance(module, nn.BatchNorm2d):
            module.running_var.uniform_(0.5, 2.0)
    x = torch.rand(1, 10, 20, 40)
    # Without the activations (whose ANN forms inductor computes its own way, within float
    # tolerance), what is left must be bit for bit the eager values.
    identity = {nn.GELU: lambda m: nn.Identity(), nn.SiLU: lambda m: nn.Identity()}
    linear = neurons.convert(ann, identity)
    snn = neurons.convert(ann, D=8)
    neurons.calibrate(snn, [x])
    nodes = [m for m in snn.modules() if isinstance(m, neurons.MultiLevelNode)]
    with torch.no_grad(), torch.compiler.config.patch(force_disable_caches=True):
        want_linear, want_snn = linear(x), snn(x)
        want_counts = [n.last_counts.clone() for n in nodes]
        torch._dynamo.reset()
        exact_linear = optimize(linear)(x)
        exact_snn = optimize(snn)(x)
    # (With exact=False the values differ in their last bits here: inductor's own sums.)
    assert torch.equal(exact_linear, want_linear)
    assert torch.equal(exact_snn, want_snn)
    for node, want in zip(nodes, want_counts, strict=True):
        assert torch.equal(node.last_counts, want), node
        assert want.abs().sum() > 0  # the neurons fire: the comparison is not between zeros


def test_exact_compile_registers_a_lowering_for_every_eager_kernel() -> None:
    from torch._inductor.lowering import lowerings

    from neurofeat.models.inference import _exact_table, _table_exclusions

    kept = _table_exclusions(_exact_table())
    names = {op._overloadpacket.__name__ for op in kept}
    assert names == {"native_layer_norm", "native_batch_norm", "_native_batch_norm_legit",
                     "_native_batch_norm_legit_no_training"}  # fmt: skip
    assert all(op in lowerings for op in kept)


def test_compiled_attention_and_descriptors_train_through_the_explicit_ops() -> None:
    # The opaque operators have no autograd formula: with gradients the compiled model
    # traces the torch ops instead, and its gradients are eager's.
    from neurofeat.models.heads import dense_descriptors
    from neurofeat.models.maxvit import PartitionSelfAttention

    torch.manual_seed(0)
    attn = PartitionSelfAttention(16, 8)
    x = torch.randn(3, 25, 16, requires_grad=True)

    def loss(module, x):
        return dense_descriptors(module(x).reshape(3, 5, 5, 16).permute(0, 3, 1, 2)).sum()

    compiled = torch.compile(lambda x: loss(attn, x), backend="aot_eager", fullgraph=True)
    (got,) = torch.autograd.grad(compiled(x), x)
    (want,) = torch.autograd.grad(loss(attn, x), x)
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)


def test_custom_operators_match_their_fake_implementations() -> None:
    from neurofeat.models import maxvit  # noqa: F401  (registers the operators)

    qkv = torch.randn(4, 25, 2, 24).transpose(1, 2)  # the strided q / k / v of the networks
    q, k, v = qkv.chunk(3, dim=-1)
    torch.library.opcheck(torch.ops.neurofeat.partition_attention, (q, k, v, 8**-0.5),
                          test_utils=("test_schema", "test_faketensor"))  # fmt: skip
    raw = torch.randn(2, 16, 3, 5).contiguous(memory_format=torch.channels_last)
    torch.library.opcheck(torch.ops.neurofeat.dense_descriptors, (raw, 8, 1e-6),
                          test_utils=("test_schema", "test_faketensor"))  # fmt: skip


class _ConvLayouts(torch.utils._python_dispatch.TorchDispatchMode):
    """Records the memory format of every 2-D convolution's input."""

    def __init__(self) -> None:
        super().__init__()
        self.nchw: list[tuple[int, ...]] = []
        self.seen = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func is torch.ops.aten.convolution.default and args[0].ndim == 4:
            self.seen += 1
            x = args[0]
            if torch._prims_common.suggest_memory_format(x) != torch.channels_last:
                self.nchw.append(tuple(x.shape))
        return func(*args, **(kwargs or {}))


@pytest.mark.parametrize("name", ["superevent", "ann", "snn"])
def test_every_eager_convolution_reads_channels_last(name: str) -> None:
    # The exact compile's guarantee rests on this: inductor lays convolutions out channels-last,
    # and mkldnn's sums depend on the layout, so an eager NCHW convolution would part the
    # compiled SNN's counts from the eager ones.
    rec = load_sample()
    x = torch.from_numpy(rec.surface(rec.reference_times(1)[0], (40, 80)))[None]
    if name == "snn":
        model = load_model(name, recording=rec, resolution=(40, 80), calibration_samples=1)
        model = model.model
    else:
        model = build_model(name).eval()
    mode = _ConvLayouts()
    with torch.no_grad(), mode:
        model(x)
    assert mode.seen > 10
    assert mode.nchw == []
