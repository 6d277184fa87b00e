"""Energy and firing rates along a recording (issue 28): ``energy.profile_many``, the commands'
``--every`` / ``--windows``, and the same totals, bit for bit, for 1 and 2 ranks."""

from __future__ import annotations

import json
import os
import socket

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

import energy
from neurofeat.app.cli import main
from neurofeat.input import load_recording
from neurofeat.input.sample import sample_path
from neurofeat.input.timeline import active_fraction, parse_duration, window_times

RES = (80, 120)


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def sample():
    return sample_path()


def test_window_times_and_durations():
    assert parse_duration("50ms") == 50_000 and parse_duration("0.1s") == 100_000
    assert parse_duration("250us") == 250
    assert window_times(0, 200_000, every_us=50_000) == [100_000, 150_000, 200_000]
    assert window_times(0, 200_000, count=3) == [100_000, 150_000, 200_000]
    assert window_times(1_000, 9_000, count=2) == [5_000, 9_000]  # short: from halfway
    with pytest.raises(ValueError, match="whole number of at least 1 us"):
        parse_duration("0.5us")
    with pytest.raises(ValueError, match="not a number with a unit"):
        parse_duration("fast")
    with pytest.raises(ValueError, match=r"longer than the recording's span to profile: 100 ms"):
        window_times(0, 200_000, every_us=150_000)


def test_profile_many_is_a_hand_loop_of_profile(sample):
    from neurofeat.models import load_model

    rec = load_recording(sample)
    snn = load_model("snn", recording=rec, resolution=RES, calibration_samples=2).model
    times = rec.reference_times(4)
    xs = [torch.from_numpy(rec.surface(t, RES))[None] for t in times]
    many = energy.profile_many(snn, ((x, {"t": t}) for x, t in zip(xs, times, strict=True)))
    reports = [energy.profile(snn, x) for x in xs]
    assert list(many.rows["t"]) == times
    for c in ("macs", "synops", "acs", "neuron_updates", "energy_pj"):
        assert list(many.rows[c]) == [r.totals[c] for r in reports]
    totals = many.totals().set_index("total")
    values = np.array([r.energy_pj for r in reports])
    assert totals.loc["energy_pj", "mean"] == pytest.approx(values.mean(), rel=1e-12)
    assert totals.loc["energy_pj", "std"] == pytest.approx(values.std(ddof=1), rel=1e-9)
    lo, hi = totals.loc["energy_pj", "ci_lo"], totals.loc["energy_pj", "ci_hi"]
    assert lo <= values.mean() <= hi and totals.loc["synops", "sum"] == sum(
        r.totals["synops"] for r in reports)  # fmt: skip
    layers = many.layers().set_index("name")
    first = reports[0].by_layer().set_index("name")
    mean = np.mean([r.by_layer().set_index("name")["energy_pj"] for r in reports], axis=0)
    assert np.allclose(layers.loc[first.index, "energy_pj_mean"], mean, rtol=1e-12)
    fired = reports[0].firing.set_index("name")["fired_fraction"]
    assert layers.loc[fired.index, "fired_mean"].notna().all()
    with pytest.raises(ValueError, match="no inputs"):
        energy.profile_many(snn, [])


def test_energy_every_reports_each_window_and_the_interval(sample, tmp_path, capsys):
    out = tmp_path / "e.json"
    argv = ["--every", "50ms", "--format", "json", "--out", out, "--no-progress"]
    code, _, err = _run(capsys, "energy", "--events", sample, "--resolution", "80x120", *argv)
    assert code == 0, err
    doc = json.loads(out.read_text())
    rec = load_recording(sample)
    t0 = rec.t_range_us[0]
    times = window_times(*rec.t_range_us, every_us=50_000)
    assert doc["count"] == len(times) == len(doc["rows"]) and doc["windows"]["every"] == "50ms"
    assert [r["time_s"] for r in doc["rows"]] == [(t - t0) / 1e6 for t in times]
    for row, t in zip(doc["rows"], times, strict=True):  # the surfaces the commands make
        assert row["active_fraction"] == active_fraction(rec.surface(t, RES))
    totals = {r["total"]: r for r in doc["totals"]}
    energies = [r["energy_pj"] for r in doc["rows"]]
    assert totals["energy_pj"]["mean"] == pytest.approx(np.mean(energies), rel=1e-12)
    assert doc["schema"] == "neurofeat.report/1" and doc["command"] == "energy"
    csv = tmp_path / "e.csv"
    code, _, _ = _run(capsys, "energy", "--events", sample, "--resolution", "80x120",
                      "--windows", "3", "--format", "csv", "--out", csv, "--plot",
                      tmp_path / "e.png", "--no-progress")  # fmt: skip
    assert code == 0 and len(csv.read_text().strip().splitlines()) == 4
    assert (tmp_path / "e.png").read_bytes()[:4] == b"\x89PNG"
    code, text, _ = _run(capsys, "firing-rates", "--events", sample, "--resolution", "80x120",
                         "--windows", "3", "--no-progress")  # fmt: skip
    assert code == 0 and "fraction fired over 3 windows" in text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--every", "0.5us"], "whole number of at least 1 us"),
        (["--every", "1s"], "longer than the recording's span to profile: 99.945 ms from 100 ms"),
        (["--windows", "0"], "--windows 0: expected a positive count"),
        (["--every", "50ms", "--recipe", "all"], "--recipe all compares recipes on one surface"),
    ],
)
def test_bad_windows_end_in_one_line(sample, capsys, argv, message):
    code, out, err = _run(capsys, "energy", "--events", sample, "--resolution", "80x120", *argv)
    assert code == 2 and err.count("\n") == 1 and message in err and out == ""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank(rank: int, world: int, port: int, argv: list[str]) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))  # fmt: skip
    torch.set_num_threads(1)
    code = main(argv)
    # A spawned child's interpreter exit now and then aborts in a C++ destructor ("terminate
    # called without an active exception") after its work is done; end it at once instead.
    os._exit(0 if code == 0 else 1)


def test_one_and_two_ranks_give_the_same_report_bit_for_bit(sample, tmp_path, capsys):
    argv = ["energy", "--events", str(sample), "--resolution", "80x120", "--windows", "5",
            "--format", "json", "--no-progress"]  # fmt: skip
    assert main([*argv, "--out", str(tmp_path / "one.json")]) == 0
    mp.spawn(_rank, args=(2, _free_port(), [*argv, "--out", str(tmp_path / "two.json")]),
             nprocs=2, join=True)  # fmt: skip
    one, two = (json.loads((tmp_path / f).read_text()) for f in ("one.json", "two.json"))
    assert one == two  # rows, totals, layers, header: the same bits


def _failing_rank(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))  # fmt: skip
    torch.distributed.init_process_group("gloo")
    net = torch.nn.Conv2d(2, 2, 1)
    inputs = [torch.rand(1, 2, 4, 4), torch.rand(1, 3, 4, 4)]  # input 1 (rank 1's) is wrong
    try:
        energy.profile_many(net, inputs)
    except RuntimeError as err:
        with open(os.path.join(out, f"rank{rank}.txt"), "w") as f:
            f.write(str(err))
    finally:
        torch.distributed.destroy_process_group()
    os._exit(0)  # as _rank: no interpreter teardown in the spawned child


def test_a_failing_rank_ends_every_rank_with_its_one_line_error(tmp_path):
    mp.spawn(_failing_rank, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    errors = [(tmp_path / f"rank{r}.txt").read_text() for r in (0, 1)]
    assert errors[0] == errors[1] and errors[0].startswith("rank 1: RuntimeError:")
    assert "\n" not in errors[0]


def _prepared(folder, n_ids: int = 3, h: int = 80, w: int = 120):
    from .prepared_layout import random_surface, save_sg_matches, save_time_surface

    ids = [f"{10 + k:08d}" for k in range(n_ids)]
    for sub in ("time_surfaces", "sg_matches"):
        (folder / sub).mkdir(parents=True)
    for k, image_id in enumerate(ids):
        save_time_surface(folder / "time_surfaces" / f"{image_id}.npz", random_surface(h, w, k))
    kp = np.array([[5.0, 5.0], [20.0, 30.0]])
    for a, b in zip(ids, ids[1:], strict=False):
        save_sg_matches(folder / "sg_matches" / f"{a}_{b}.npz", kp, kp, np.arange(2), a, b)
    return folder


def test_energy_over_a_data_set_profiles_every_labelled_frame(tmp_path, capsys):
    from neurofeat.data import SimulatorConfig, simulate, write_ecd_sequence
    from neurofeat.data.prepared import PreparedSequence
    from neurofeat.models import load_model

    root = tmp_path / "data" / "test" / "ddd20"
    _prepared(root / "rec1")
    _prepared(root / "rec2", n_ids=2)
    ecd = write_ecd_sequence(simulate(SimulatorConfig(duration_s=0.3, seed=5)), tmp_path / "ecd")
    out = tmp_path / "d.json"
    code, _, err = _run(capsys, "energy", tmp_path / "data", ecd, "--model", "ann",
                        "--resolution", "80x120", "--every", "100ms", "--format", "json",
                        "--out", out, "--no-progress")  # fmt: skip
    assert code == 0, err
    doc = json.loads(out.read_text())
    sequences = [r["sequence"] for r in doc["rows"]]
    assert sequences == ["rec1"] * 3 + ["rec2"] * 2 + ["ecd"] * 2  # frames; 100 ms windows
    per = {r["sequence"]: r for r in doc["per_sequence"]}
    assert per["rec1"]["count"] == 3 and per["ecd"]["count"] == 2
    ann = load_model("ann").model  # a hand loop over one prepared frame
    s = PreparedSequence(root / "rec1").surface("00000010")
    from neurofeat.input.crop import center_crop

    x = torch.from_numpy(np.ascontiguousarray(center_crop(s, RES)))[None]
    assert doc["rows"][0]["energy_pj"] == energy.profile(ann, x).energy_pj
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = _run(capsys, "energy", empty, "--model", "ann")
    assert code == 2 and err.count("\n") == 1 and str(empty) in err
