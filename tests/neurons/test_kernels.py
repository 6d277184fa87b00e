"""The fused numba kernel gives bit-for-bit the torch cell-table outputs (and the closed form)."""

import pytest
import torch

from neurons import SpikingGELU, SpikingSiLU
from neurons.kernels import build_kernel_table, kernel_lookup


def _probe(node, dtype: torch.dtype, bound: float) -> torch.Tensor:
    """Random inputs, every breakpoint and both its neighbours, special values, random bits."""
    b = node._table(torch.empty(0, dtype=dtype))
    b = b.breakpoints if hasattr(b, "breakpoints") else b
    inf = torch.tensor(float("inf"), dtype=dtype)
    int_dtype = torch.int32 if dtype == torch.float32 else torch.int64
    info = torch.iinfo(int_dtype)
    bits = torch.randint(info.min, info.max, (20000,), dtype=int_dtype)
    special = [0.0, -0.0, float("inf"), float("-inf"), float("nan"), 1e-30, -1e-30, 1e30, -1e30]
    return torch.cat(
        [
            torch.randn(20000, dtype=dtype) * bound,
            (torch.rand(20000, dtype=dtype) - 0.5) * 4 * bound,
            b,
            torch.nextafter(b, -inf),
            torch.nextafter(b, inf),
            torch.tensor(special, dtype=dtype),
            bits.view(dtype),
        ]
    )


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("bound", [0.5, 3.0, 40.0, 300.0])
@pytest.mark.parametrize("cls", [SpikingGELU, SpikingSiLU])
def test_kernel_equals_the_torch_cell_table_bit_for_bit(cls, bound, dtype):
    node = cls(**{cls.bound_name: bound})
    table = node._kernel_table(dtype)
    assert table is not None and node.uses_kernel(dtype)
    x = _probe(node, dtype, bound)
    got, want = kernel_lookup(x, table), node._evaluate(x, node._table(x))
    assert torch.equal(torch.isnan(got), torch.isnan(x))
    assert torch.equal(got.nan_to_num(123.0), want.nan_to_num(123.0))
    if dtype == torch.float64:
        return  # float64 rounding noise in the closed form can flip a count 1 ulp past b
    # The closed form itself overflows to NaN (inf * 0) at huge |x|; compare below that.
    moderate = x.abs() < 1e30
    closed = node.count_fn(x[moderate].double()).to(dtype) * node.step
    assert torch.equal(got[moderate], closed)


def test_kernel_cells_hold_distinct_breakpoints_and_grow_finer_with_the_bound():
    subs = []
    for bound in (3.0, 40.0, 300.0):
        node = SpikingGELU(y_max=bound)
        table = build_kernel_table(node._boundaries, node._counts, node.gamma, torch.float32)
        thresholds = torch.from_numpy(table.cells[0::3])
        inside = thresholds[torch.isfinite(thresholds)]  # a breakpoint strictly inside its cell
        assert torch.isin(inside, table.breakpoints).all()
        assert torch.unique(inside).numel() == inside.numel() > 0.5 * node.num_breakpoints
        subs.append(table.sub_bits)
    assert subs == sorted(subs) and subs[-1] > subs[0]


@pytest.fixture
def two_threads():
    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(previous)


def test_passes_split_over_threads_equal_the_torch_path(two_threads):
    from neurons import MSFNode
    from neurons.functional import msf_reconstruct
    from neurons.kernels import msf_reconstruct_fused

    node = SpikingSiLU(x_max=6.0)
    x = torch.randn(1_000_003) * 4  # a ragged split over the threads
    fused = kernel_lookup(x, node._kernel_table(torch.float32))
    assert torch.equal(fused, node._evaluate(x, node._table(x)))
    assert torch.equal(msf_reconstruct_fused(x, 0.125, 32), msf_reconstruct(x, 0.125, 32))
    assert torch.equal(MSFNode(D=32, x_max=4.0)(x), msf_reconstruct(x, 0.125, 32))


def test_kernel_lookup_refuses_a_tensor_of_another_dtype():
    node = SpikingGELU(y_max=2.0)
    with pytest.raises(ValueError, match="float32"):
        kernel_lookup(torch.zeros(3, dtype=torch.float64), node._kernel_table(torch.float32))


def test_environment_switch_sends_the_forward_to_the_torch_path(monkeypatch):
    node = SpikingGELU(y_max=2.0)
    x = torch.randn(1000)
    fused = node(x)
    monkeypatch.setenv("NEUROFEAT_KERNELS", "torch")
    assert not node.uses_kernel()
    assert torch.equal(node(x), fused)


def test_low_precision_and_empty_inputs_take_the_torch_path():
    node = SpikingSiLU(x_max=2.0)
    assert not node.uses_kernel(torch.float16)
    x = torch.linspace(-3, 3, 101, dtype=torch.bfloat16)
    assert node(x).dtype == torch.bfloat16
    assert node(torch.empty(0, 3)).shape == (0, 3)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("step, D", [(0.125, 32), (0.1, 32), (1 / 3, 7), (1e-3, 1000)])
def test_fused_msf_equals_the_torch_formula_bit_for_bit(step, D, dtype):
    from neurons.functional import msf_reconstruct
    from neurons.kernels import msf_reconstruct_fused

    half_steps = torch.arange(-20, 2 * D + 20, dtype=dtype) * (step / 2)  # exact ties
    special = torch.tensor([0.0, -0.0, float("inf"), float("-inf"), float("nan")], dtype=dtype)
    x = torch.cat([torch.randn(20000, dtype=dtype) * step * D, half_steps, special])
    inf = torch.tensor(float("inf"), dtype=dtype)
    x = torch.cat([x, torch.nextafter(x, inf), torch.nextafter(x, -inf)])
    got, want = msf_reconstruct_fused(x, step, D), msf_reconstruct(x, step, D)
    assert torch.equal(torch.isnan(got), torch.isnan(want))
    assert torch.equal(got.nan_to_num(-1.0), want.nan_to_num(-1.0))
    assert torch.equal(got.signbit(), want.signbit())


def test_msf_node_takes_the_fused_path_and_its_gradient_is_unchanged(monkeypatch):
    from neurons import MSFNode

    x = (torch.randn(2, 3, 8, 8) * 2).requires_grad_(True)
    results = []
    for backend in ("kernel", "torch"):
        monkeypatch.setenv("NEUROFEAT_KERNELS", backend)
        node = MSFNode(D=8, x_max=4.0)
        out = node(x)
        (grad,) = torch.autograd.grad(out.sum(), x)
        results.append((out.detach(), grad, node.last_counts))
    (a, ga, ca), (b, gb, cb) = results
    assert torch.equal(a, b) and torch.equal(ga, gb) and torch.equal(ca, cb)


@pytest.mark.parametrize(
    "make",
    [
        lambda t: t.to(memory_format=torch.channels_last),
        lambda t: t.permute(0, 2, 3, 1),
        lambda t: t[:, ::2],  # not dense: computed on a contiguous copy
    ],
)
def test_fused_neurons_keep_a_dense_input_memory_format(make, monkeypatch):
    from neurons import MSFNode
    from neurons.kernels import _is_dense

    x = make(torch.randn(2, 8, 5, 6) * 2)
    for node in (SpikingGELU(y_max=3.0), SpikingSiLU(x_max=3.0), MSFNode(D=8, x_max=2.0)):
        out = node(x)
        assert out.shape == x.shape
        assert (out.stride() == x.stride()) == _is_dense(x)
        monkeypatch.setenv("NEUROFEAT_KERNELS", "torch")
        node.reset()
        assert torch.equal(out, node(x.contiguous()))
        monkeypatch.delenv("NEUROFEAT_KERNELS")


def _every_kernel(x: torch.Tensor) -> list[torch.Tensor]:
    """The outputs of every kernel on ``x``: both lookups, MSF, counts and the histogram."""
    from neurons.energy_kernels import count_histogram_fused
    from neurons.kernels import counts_from_output, msf_reconstruct_fused

    by_key, two_level = SpikingSiLU(x_max=3.0), SpikingGELU(y_max=300.0)
    tables = [node._kernel_table(x.dtype) for node in (by_key, two_level)]
    assert [t.kernel for t in tables] == ["lookup_by_key", "lookup"] or x.dtype != torch.float32
    counts = counts_from_output(x, 0.25)
    return [
        *(kernel_lookup(x, t) for t in tables),
        msf_reconstruct_fused(x, 0.125, 32),
        counts,
        *count_histogram_fused(counts, -20, 20),
    ]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_passes_run_in_torch_openmp_pool_and_equal_one_thread(dtype, two_threads, monkeypatch):
    import os

    import neurons.kernels as kernels

    if kernels._openmp() is None:
        pytest.skip("torch runs without a GNU OpenMP runtime here: passes take one thread")
    if {"OMP_THREAD_LIMIT", "OMP_DYNAMIC"} & set(os.environ):
        pytest.skip("the OpenMP environment may shrink the team below the two threads asked")
    x = torch.randn(3 * kernels._GRAIN + 7, dtype=dtype) * 4  # a ragged split
    out = torch.empty_like(x)  # alive while the kernels write it
    words = (0, 0, 0, 0, *kernels._tensor_words(out))  # msf(x, step 0.0, 0 levels, out)
    assert kernels._pass("msf", x, *words) == 2  # the team that ran it (written by thread 0)
    parallel = _every_kernel(x)
    monkeypatch.setattr(kernels, "_threads", lambda n: 1)
    assert kernels._pass("msf", x, *words) == 1
    for got, want in zip(parallel, _every_kernel(x), strict=True):
        assert torch.equal(got.nan_to_num(7.0), want.nan_to_num(7.0))


def test_passes_without_openmp_run_on_the_calling_thread(two_threads, monkeypatch):
    import neurons.kernels as kernels

    x = torch.randn(5 * kernels._GRAIN) * 4
    want = _every_kernel(x)
    monkeypatch.setattr(kernels, "_openmp", lambda: None)  # e.g. torch's native thread pool
    assert kernels._threads(x.numel()) == 1
    out = torch.empty_like(x)
    assert kernels._pass("msf", x, 0, 0, 0, 0, *kernels._tensor_words(out)) == 1
    for got, ref in zip(_every_kernel(x), want, strict=True):
        assert torch.equal(got, ref)


def test_copies_and_pickles_of_a_neuron_read_their_own_tables():
    import copy
    import gc
    import pickle

    node = SpikingSiLU(x_max=3.0)
    x = torch.randn(100_000) * 3
    want = node(x)  # builds the table and its argument words
    clone = copy.deepcopy(node)
    pickled = pickle.dumps(node)
    del node
    gc.collect()
    _ = [torch.full((100_000,), 7.0) for _ in range(20)]  # reuse the freed memory
    assert torch.equal(clone(x), want)
    assert torch.equal(pickle.loads(pickled)(x), want)


def test_kernel_lookup_reads_negated_views_and_zero_tensors_by_value():
    node = SpikingSiLU(x_max=3.0)
    table = node._kernel_table(torch.float32)
    negated = (torch.randn(50, dtype=torch.cfloat) * 3).conj().imag  # a lazily negated view
    assert negated.is_neg()
    assert torch.equal(kernel_lookup(negated, table), kernel_lookup(negated.clone(), table))
    zeros = torch._efficientzerotensor(7)
    assert torch.equal(kernel_lookup(zeros, table), kernel_lookup(torch.zeros(7), table))


def test_kernel_table_refuses_arrays_the_kernels_would_misread():
    import dataclasses

    import numpy as np

    from neurons.kernels import KernelTable

    table = SpikingGELU(y_max=300.0)._kernel_table(torch.float32)
    with pytest.raises(ValueError, match="cells"):
        dataclasses.replace(table, cells=table.cells.astype(np.float64))
    with pytest.raises(ValueError, match="blocks"):
        dataclasses.replace(table, blocks=table.blocks.astype(np.int64))
    with pytest.raises(ValueError, match="contiguous"):
        KernelTable(torch.float32, 0, None, np.zeros(6 << 16, np.float32)[::2], table.breakpoints)


def test_signed_zero_steps_are_not_confused():
    from neurons.kernels import counts_from_output

    x = torch.tensor([1.0, -2.0, 0.5])
    for step in (0.0, -0.0, 0.0):
        got, want = counts_from_output(x, step), torch.round(x / step)
        assert torch.equal(got, want) and torch.equal(got.signbit(), want.signbit())


@pytest.mark.parametrize("cls", [SpikingGELU, SpikingSiLU])
def test_direct_forward_equals_spikingjelly_step_path(cls, monkeypatch):
    node = cls(**{cls.bound_name: 3.0})
    inputs = [
        torch.randn(2, 8, 5, 6) * 3,
        (torch.randn(2, 8, 5, 6) * 3).to(memory_format=torch.channels_last),
        (torch.randn(8, 6) * 3).t(),
        torch.randn(8, 6, dtype=torch.float64)[:, ::2],
        torch.tensor(2.5),
        torch.randn(0, 3),
    ]
    direct = []
    for x in inputs:
        assert node._direct_table(x) is not None
        out = node(x)
        direct.append((out, out.stride(), node.last_counts))
    monkeypatch.setattr(type(node), "_direct_table", lambda self, x: None)
    for x, (out, stride, counts) in zip(inputs, direct, strict=True):
        node.reset()
        ref = node(x)
        assert torch.equal(out, ref) and stride == ref.stride()
        assert torch.equal(counts, node.last_counts)


def test_direct_forward_is_skipped_where_the_step_path_has_work():
    node = SpikingSiLU(x_max=3.0)
    x = torch.randn(4, 3)
    assert node._direct_table(x) is not None
    assert node._direct_table(x.requires_grad_()) is None  # a graph to build
    with torch.no_grad():
        assert node._direct_table(x) is not None
    node.step_mode = "m"
    assert node._direct_table(x) is None
    node.step_mode = "s"
    node.store_v_seq = True
    assert node._direct_table(x) is None
    assert SpikingSiLU()._direct_table(x) is None  # not calibrated: the step path raises


def test_neurons_run_under_inference_mode():
    from neurons import MSFNode

    x = torch.randn(6, 5) * 2
    for node in (SpikingGELU(y_max=3.0), SpikingSiLU(x_max=3.0), MSFNode(D=8, x_max=2.0)):
        want = [(node(x), node.last_counts) for _ in range(2)]  # two steps (MSF: with state)
        node.reset()
        with torch.inference_mode():
            for out, counts in want:
                assert torch.equal(node(x), out) and torch.equal(node.last_counts, counts)


def test_passes_from_several_python_threads_at_once(two_threads):
    from concurrent.futures import ThreadPoolExecutor

    from neurons.functional import msf_reconstruct
    from neurons.kernels import msf_reconstruct_fused

    inputs = [torch.randn(200_000 + 1000 * k) * (k + 1) for k in range(8)]
    with ThreadPoolExecutor(max_workers=4) as pool:
        outs = list(pool.map(lambda x: msf_reconstruct_fused(x, 0.125, 32), inputs))
    for x, out in zip(inputs, outs, strict=True):
        assert torch.equal(out, msf_reconstruct(x, 0.125, 32))


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch.compile's own jit.script use
@pytest.mark.filterwarnings("ignore:There is a performance drop:UserWarning")  # vmap fallback
@pytest.mark.parametrize("kind", ["msf", "gelu"])
def test_compile_and_torch_func_take_the_torch_path_and_agree(kind):
    from neurons import MSFNode

    node = MSFNode(D=8, x_max=2.0) if kind == "msf" else SpikingGELU(y_max=3.0)
    x, t = torch.randn(64) * 2, torch.randn(64)
    eager = node(x)
    node.reset()
    assert torch.equal(torch.compile(node, backend="eager")(x), eager)
    node.reset()
    out, _ = torch.func.jvp(node, (x,), (t,))
    assert torch.equal(out, eager)
    if kind == "msf":
        node.reset()
        assert torch.equal(torch.func.vmap(node)(x.view(8, 8)).reshape(-1), eager)


def test_msf_spike_accepts_a_tensor_step_and_a_step_below_the_dtype():
    from neurons import MSFNode
    from neurons.functional import msf_reconstruct
    from neurons.surrogate import msf_spike

    u = torch.randn(10) * 0.5
    step = torch.tensor([0.1, 0.2] * 5)
    assert torch.equal(msf_spike(u, step, 8), msf_reconstruct(u, step, 8))
    x = torch.randn(8)
    tiny = MSFNode(D=4, x_max=1e-45)  # the step rounds to 0 in float32: inf / NaN, no error
    assert torch.equal(tiny(x).nan_to_num(-1.0), msf_reconstruct(x, tiny.step, 4).nan_to_num(-1.0))


@pytest.mark.parametrize("value", ["torch", "0", "OFF", "false"])
def test_environment_values_that_switch_the_kernels_off(value, monkeypatch):
    from neurons.kernels import kernels_enabled

    monkeypatch.setenv("NEUROFEAT_KERNELS", value)
    assert not kernels_enabled()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_fused_counts_and_histogram_equal_the_torch_expressions(dtype, monkeypatch):
    from energy.spikes import count_histogram
    from neurons.energy_kernels import count_histogram_fused
    from neurons.kernels import counts_from_output

    step = 0.1
    k = torch.randint(-5, 40, (50_000,)).to(dtype)
    out = torch.cat([k * step, torch.tensor([float("nan"), float("inf"), -0.0], dtype=dtype)])
    counts = counts_from_output(out, step)
    want = torch.round(out / step)
    assert torch.equal(counts.nan_to_num(7.0), want.nan_to_num(7.0))
    assert torch.equal(counts.signbit(), want.signbit())
    hist, outside = count_histogram_fused(counts, -3, 30)
    monkeypatch.setenv("NEUROFEAT_KERNELS", "torch")
    # (the torch path's int8 conversion bins NaN and inf as 0: compare on the finite counts)
    ref_hist, _ = count_histogram(counts[torch.isfinite(counts)], -3, 30)
    assert torch.equal(hist, ref_hist)
    in_range = ((counts >= -3) & (counts <= 30)).sum()
    assert int(outside) == counts.numel() - int(in_range)  # NaN and inf are outside


@pytest.mark.parametrize("dtype, atol", [(torch.float32, 1e-4), (torch.float64, 1e-12)])
@pytest.mark.parametrize("name, bound", [("gelu", 3.0), ("silu", 5.0), ("silu", 0.3)])
def test_fused_wavelet_backward_matches_the_torch_slope(name, bound, dtype, atol, monkeypatch):
    """The signed neurons' fused backward (a slope table in float32, the closed form in
    float64) gives the torch path's straight-through gradient: the same clipped inputs (0),
    NaN where torch has NaN, and slopes within ``atol``, in the input's memory format."""
    from neurons import SpikingGELU, SpikingSiLU

    cls = SpikingGELU if name == "gelu" else SpikingSiLU
    x = torch.randn(2, 8, 20, 30, dtype=dtype) * 4
    special = [0.0, -0.0, 1e-30, -1e-30, float("inf"), float("-inf"), float("nan"), -100.0, bound]
    x.view(-1)[: len(special)] = torch.tensor(special, dtype=dtype)
    x = x.to(memory_format=torch.channels_last).requires_grad_(True)
    g = torch.randn(2, 8, 20, 30, dtype=dtype)
    grads = []
    for backend in ("kernel", "torch"):
        monkeypatch.setenv("NEUROFEAT_KERNELS", backend)
        node = cls(**{cls.bound_name: bound})
        (grad,) = torch.autograd.grad(node(x), x, g)
        grads.append(grad)
    fused, reference = grads
    assert fused.stride() == x.stride()
    assert torch.equal(fused.isnan(), reference.isnan())
    assert torch.equal(fused == 0, reference == 0)
    finite = torch.isfinite(reference)
    assert float((fused - reference)[finite].abs().max()) <= atol
