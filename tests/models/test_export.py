"""ONNX export (issue 15): the neurons export exactly, the networks run in onnxruntime with the
outputs of PyTorch, the command writes a file onnxruntime loads."""

from __future__ import annotations

import re

import pytest
import torch
from torch import nn

import neurons
from neurofeat.models import build_model

pytest.importorskip("onnxscript", reason="the onnx extra is not installed")
pytest.importorskip("onnxruntime", reason="the onnx extra is not installed")

from neurofeat.models.export import export_onnx, onnx_session, run_onnx  # noqa: E402


class _Neurons(nn.Module):
    """Every neuron type on the same input, outputs as a dict like the networks'."""

    def __init__(self) -> None:
        super().__init__()
        self.gelu = neurons.SpikingGELU(y_max=2.0)
        self.silu = neurons.SpikingSiLU(x_max=3.0)
        self.msf = neurons.MSFNode(D=8, x_max=1.5)
        self.signed = neurons.SignedMSFNode(D=4, x_max=1.0)

    def forward(self, x: torch.Tensor):
        for node in (self.msf, self.signed):
            node.reset()
        return _Dict(gelu=self.gelu(x), silu=self.silu(x), msf=self.msf(x), signed=self.signed(x))


class _Dict(dict):
    def to_dict(self) -> dict:
        return dict(self)


def test_every_neuron_exports_bit_for_bit(tmp_path) -> None:
    # Inputs around every breakpoint of the wavelet neurons (both sides, a few ulps) and on
    # the MSF grid, plus specials.
    net = _Neurons().eval()
    points = [net.gelu._boundaries.float(), net.silu._boundaries.float()]
    points.append(torch.arange(-40, 41) * 0.1875)
    probe = torch.cat(points)
    near = torch.cat([probe, torch.nextafter(probe, probe - 1), torch.nextafter(probe, probe + 1)])
    specials = torch.tensor([0.0, -0.0, float("inf"), -float("inf"), float("nan"), 1e30, -1e30])
    x = torch.cat([near, specials, torch.randn(2000) * 3])
    n = x.numel() - x.numel() % 8
    x = x[:n].reshape(1, 8, n // 8)
    with torch.no_grad():
        want = net(x)
    path = tmp_path / "neurons.onnx"
    names = export_onnx(net, x, path)
    got = run_onnx(onnx_session(path, threads=1), x)
    for name in names:
        torch.testing.assert_close(got[name], want[name], rtol=0, atol=0, equal_nan=True)
    assert all((want[k] != 0).any() for k in want)  # not a comparison of silent neurons


def test_snn_runs_in_onnxruntime_like_pytorch(tmp_path) -> None:
    g = torch.Generator().manual_seed(3)
    x = torch.rand(1, 10, 40, 40, generator=g) * (torch.rand(1, 10, 40, 40, generator=g) < 0.2)
    model = build_model("snn", calibration_batches=[x])
    with torch.no_grad():
        want = model(x).to_dict()
        nodes = {n: m for n, m in model.named_modules() if isinstance(m, neurons.MultiLevelNode)}
        want_counts = {n: m.last_counts.clone() for n, m in nodes.items()}
    path = tmp_path / "snn.onnx"
    names = export_onnx(model, x, path, neuron_outputs=True)
    assert names[: len(want)] == list(want)
    got = run_onnx(onnx_session(path, threads=1), x)
    for key in want:
        torch.testing.assert_close(got[key], want[key], rtol=1e-4, atol=1e-5)
    # Each neuron's spike counts, read from the ONNX outputs, against PyTorch's. The neurons
    # are exact (test above), but onnxruntime's convolutions round their sums differently
    # (ulps), which moves an input across a breakpoint now and then: one level, rarely.
    assert nodes
    total = sum(c.numel() for c in want_counts.values())
    worst, differ = 0.0, 0
    for n, m in nodes.items():
        delta = (torch.round(got[f"spikes:{n}"] / m.step) - want_counts[n]).abs()
        worst, differ = max(worst, float(delta.max())), differ + int((delta != 0).sum())
    assert worst <= 1 and differ <= max(1, total // 10_000), (differ, total)


def test_export_command_writes_a_file_onnxruntime_runs(tmp_path, capsys) -> None:
    from neurofeat.app.cli import main

    out = tmp_path / "superevent.onnx"
    args = ["export", "--model", "superevent", "--resolution", "40x80", "--out", str(out)]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "onnxruntime against PyTorch" in captured.out and f"wrote {out}" in captured.err
    worst = max(float(v) for v in re.findall(r" max ([0-9.e+-]+),", captured.out))
    assert worst < 1e-4  # a network without spiking neurons: float rounding only
    session = onnx_session(out)
    assert [o.name for o in session.get_outputs()][:2] == ["logits", "prob"]
    assert session.get_inputs()[0].shape == [1, 10, 40, 80]


def test_drift_is_judged_per_output_by_the_networks_kind() -> None:
    from neurofeat.models.export import drift

    ref = {"a": torch.linspace(-1, 1, 1000), "b": torch.ones(10)}
    near = {"a": ref["a"] + 5e-5, "b": ref["b"]}
    far = {"a": ref["a"].clone(), "b": ref["b"]}
    far["a"][0] += 0.5  # one flipped count: large elementwise, small on the whole output
    assert all(r["within"] for r in drift(ref, near, spiking=False).values())
    assert not drift(ref, far, spiking=False)["a"]["within"]
    spiking = drift(ref, far, spiking=True)["a"]
    assert spiking["within"] and spiking["measure"] == "rel_l1"
    assert spiking["rel_l1"] == pytest.approx(0.5 / ref["a"].abs().sum().item(), rel=1e-6)


def test_export_refuses_drift_above_the_tolerance_unless_allowed(tmp_path, capsys, monkeypatch):
    from neurofeat.app.cli import main
    from neurofeat.models import export

    out = tmp_path / "snn.onnx"
    args = ["export", "--model", "snn", "--resolution", "80x120", "--out", str(out)]
    assert main(args) == 0  # the shipped SNN is within its tolerance
    rel = [float(v) for v in re.findall(r"rel L1 ([0-9.e+-]+)", capsys.readouterr().out)]
    assert len(rel) == 6 and max(rel) <= export.DRIFT_TOLERANCE["spiking"][1]
    monkeypatch.setitem(export.DRIFT_TOLERANCE, "spiking", ("rel_l1", 1e-12))
    out.unlink()
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "onnxruntime drifts from PyTorch" in err[0]
    assert "--allow-drift keeps it" in err[0] and not out.exists()
    assert main([*args, "--allow-drift"]) == 0
    assert "warning: onnxruntime drifts" in capsys.readouterr().err and out.is_file()


def test_export_command_refuses_an_unwritable_target(tmp_path, capsys) -> None:
    from neurofeat.app.cli import main

    target = tmp_path / "missing" / "x.onnx"
    assert (
        main(["export", "--model", "superevent", "--resolution", "40x40", "--out", str(target)])
        == 2
    )
    assert "missing" in capsys.readouterr().err


def _file_size_limited(limit_bytes: int):
    """A child whose writes past ``limit_bytes`` fail with EFBIG, as on a full disk (the
    signal that would kill it is ignored, so the write itself reports the error)."""
    import resource
    import signal

    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return apply


def test_export_onto_a_full_disk_ends_in_one_line_and_leaves_no_file(tmp_path) -> None:
    # issue 26, item 5: a torch FutureWarning reached stderr before our one line
    import subprocess
    import sys

    out = tmp_path / "superevent.onnx"
    proc = subprocess.run(
        [sys.executable, "-m", "neurofeat", "export", "--model", "superevent", "--resolution",
         "40x80", "--out", str(out)],
        capture_output=True, text=True, preexec_fn=_file_size_limited(1 << 20), timeout=600,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith("neurofeat export: error:") and "Warning" not in proc.stderr
    assert list(tmp_path.iterdir()) == []  # no partial file, no temporary
