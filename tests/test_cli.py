"""The command line end to end, on a small simulated recording written in the real formats."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest

from neurofeat.app.cli import main
from neurofeat.data import SimulatorConfig, simulate, write_ecd_sequence
from neurofeat.input.recording import load_recording, write_npz_recording

H, W = 80, 120


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 0.15 s simulated recording at 80x120 as a neurofeat .npz file."""
    seq = simulate(SimulatorConfig(width=W, height=H, duration_s=0.15, seed=5, with_depth=False))
    path = tmp_path_factory.mktemp("rec") / "events.npz"
    write_npz_recording(path, seq.events, H, W)
    return path


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_energy_json_carries_the_documented_fields(recording, tmp_path, capsys):
    out = tmp_path / "report.json"
    code, _, err = run(
        capsys, "energy", "--model", "snn", "--events", recording, "--resolution", "80x120",
        "--format", "json", "--out", out,
    )  # fmt: skip
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["model"] == "snn"
    assert doc["resolution"] == [80, 120]
    assert doc["params"] > 2_000_000
    assert doc["cost_preset"] == "fp32-45nm"
    assert doc["convention"] == "bitplane"
    totals = doc["totals"]
    assert totals["synops"] > 0 and totals["macs"] > 0
    layer_pj = sum(layer["energy_pj"] for layer in doc["layers"])
    assert totals["energy_mj"] == pytest.approx(layer_pj * 1e-9, rel=1e-9)
    assert {"name", "macs", "synops", "energy_pj"} <= set(doc["layers"][0])
    # The provenance of the weights is said plainly: the shipped trained ANN, and how it was made.
    # ... and as fields (issue 27): the same header as every command's JSON.
    assert doc["schema"] == "neurofeat.report/1" and doc["command"] == "energy"
    assert doc["weights"]["source"] == "shipped" and doc["weights"]["converted"] is True
    assert doc["weights"]["file"] == "es2feat_ann_sim.pt"
    assert doc["weights"]["note"].startswith("trained weights shipped with neurofeat")
    assert "benchmarks/pose.py --epochs" in doc["weights"]["note"]
    calibration = doc["calibration"]
    assert calibration["source"] == "calibrated" and calibration["method"] == "max"
    assert (
        calibration["batches"] == 4 and calibration["D"] == 32 and calibration["sites"] == "paper"
    )
    assert "calibr" not in doc["weights"]["note"] and "MCTS" in calibration["note"]


def test_energy_with_random_weights_says_so_for_both_compared_models(recording, tmp_path, capsys):
    out = tmp_path / "report.json"
    code, _, err = run(
        capsys, "energy", "--model", "snn", "--weights", "random", "--seed", "2", "--compare",
        "ann", "--events", recording, "--resolution", "80x120", "--format", "json", "--out", out,
    )  # fmt: skip
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["weights"] == {"source": "random", "seed": 2, "converted": True,
                              "note": "seeded random weights (seed 2)"}  # fmt: skip
    assert doc["compare"]["weights"] == {"source": "random", "seed": 2,
                                         "note": "seeded random weights (seed 2)"}  # fmt: skip
    assert doc["compare"]["model"] == "ann" and doc["compare"]["calibration"] is None


def test_energy_compare_reports_the_ratio_of_the_two_totals(recording, capsys):
    code, out, err = run(
        capsys, "energy", "--model", "ann", "--compare", "superevent", "--events", recording,
        "--resolution", "80x120", "--format", "json",
    )  # fmt: skip
    assert code == 0, err
    doc = json.loads(out)
    ratio = doc["totals"]["energy_mj"] / doc["compare"]["totals"]["energy_mj"]
    assert doc["compare"]["energy_ratio"] == pytest.approx(ratio)
    assert doc["compare"]["params"] == 1_535_683


def test_energy_table_and_plot(recording, tmp_path, capsys):
    plot = tmp_path / "energy.png"
    code, out, err = run(
        capsys, "energy", "--model", "superevent", "--events", recording, "--resolution",
        "80x120", "--plot", plot,
    )  # fmt: skip
    assert code == 0, err
    assert "TOTAL superevent @ 80x120" in out
    assert "seeded random weights" in out
    image = cv2.imread(str(plot))
    assert image is not None and image.shape[0] > 100


def test_energy_table_shows_every_column_it_lists_and_plots_like_open(recording, tmp_path, capsys):
    import os

    from neurofeat.app.energy_text import HEADERS

    plot = tmp_path / "energy.png"
    code, out, err = run(
        capsys, "energy", "--model", "superevent", "--events", recording, "--resolution",
        "80x120", "--plot", plot, "--out", tmp_path / "energy.txt", "--top", "all",
    )  # fmt: skip
    assert code == 0, err
    text = (tmp_path / "energy.txt").read_text().splitlines()
    header = next(line for line in text if line.lstrip().startswith("layer "))
    assert [h for h in HEADERS.values() if h in header] == list(HEADERS.values())  # units, all
    mask = os.umask(0)
    os.umask(mask)
    for path in (plot, tmp_path / "energy.txt"):  # one writer: the mode a plain open() gives
        assert path.stat().st_mode & 0o777 == 0o666 & ~mask


def test_energy_table_puts_the_totals_first_and_the_rest_in_an_others_row(recording, capsys):
    code, out, err = run(
        capsys, "energy", "--model", "snn", "--events", recording, "--resolution", "80x120",
        "--top", "5",
    )  # fmt: skip
    assert code == 0, err
    lines = out.splitlines()
    total = next(i for i, line in enumerate(lines) if line.startswith("TOTAL snn @ 80x120"))
    header = next(i for i, line in enumerate(lines) if line.lstrip().startswith("layer "))
    assert total < header and "GMAC" in lines[total] and "G synops" in lines[total]
    assert any(line.startswith("FIRING ") and "neuron layers" in line for line in lines[:header])
    rows = lines[header + 1 : header + 7]
    assert rows[-1].split()[0] == "others" and "layers)" in rows[-1]
    assert lines[1].startswith("# input: MCTS of") and " s from its first event" in lines[1]
    assert len(lines[0]) < 200 and "--verbose" in lines[0]  # the weights note: one short line
    code, verbose, _ = run(
        capsys, "energy", "--model", "snn", "--events", recording, "--resolution", "80x120",
        "--verbose",
    )  # fmt: skip
    assert code == 0 and "benchmarks/pose.py --epochs" in verbose.splitlines()[0]


def test_top_layers_others_row_holds_exactly_the_rest(recording):
    import torch

    import energy
    from neurofeat.app.energy_text import top_layers
    from neurofeat.input import load_recording
    from neurofeat.models import load_model

    rec = load_recording(recording)
    x = torch.from_numpy(rec.surface(rec.t_range_us[1], (80, 120)))[None]
    report = energy.profile(load_model("snn", calibrate_on=[x]).model, x)
    layers = report.by_layer()
    shown = top_layers(layers, report.firing, 7)
    assert len(shown) == 8 and shown["name"].iloc[-1] == f"others ({len(layers) - 7} layers)"
    for column in ("macs", "synops", "acs", "neuron_updates"):  # exact integer counts
        assert int(shown[column].sum()) == int(layers[column].sum())
    assert shown["energy_pj"].sum() == pytest.approx(report.totals["energy_pj"], rel=1e-9)
    kept = list(shown["name"].iloc[:-1])
    assert set(kept) == set(layers.nlargest(7, "energy_pj")["name"])  # the costliest ...
    assert kept == [n for n in layers["name"] if n in kept]  # ... in the network's order
    neurons = set(report.firing["name"])
    everything = top_layers(layers, report.firing, None)
    fired = everything.set_index("name")["fired"]
    pairs = zip(report.firing["name"], report.firing["fired_fraction"], strict=True)
    assert all(fired[n] == pytest.approx(100 * f) for n, f in pairs)
    assert fired.drop(index=list(neurons)).isna().all()


def test_energy_csv_has_one_row_per_layer(recording, tmp_path, capsys):
    out = tmp_path / "layers.csv"
    code, _, err = run(
        capsys, "energy", "--model", "superevent", "--events", recording, "--resolution",
        "80x120", "--format", "csv", "--out", out,
    )  # fmt: skip
    assert code == 0, err
    import pandas as pd

    df = pd.read_csv(out)
    assert df["name"].is_unique
    assert {"macs", "synops", "energy_pj"} <= set(df.columns)


def test_firing_rates_lists_every_neuron_layer(recording, capsys):
    code, out, err = run(
        capsys, "firing-rates", "--events", recording, "--resolution", "80x120",
        "--format", "json",
    )  # fmt: skip
    assert code == 0, err
    layers = json.loads(out)["layers"]
    # 6 GELU + 32 SiLU + the head and semantic-branch ReLUs.
    assert len(layers) >= 40
    for layer in layers:
        assert 0.0 <= layer["fired_fraction"] <= 1.0


def test_info_lists_the_spiking_sites(recording, capsys):
    code, out, err = run(capsys, "info", "--model", "snn", "--events", recording, "--resolution",
                         "80x120", "--format", "json")  # fmt: skip
    assert code == 0, err
    info = json.loads(out)
    by_type = info["spiking_sites_by_type"]
    assert by_type["SpikingGELU"] == 6
    assert by_type["SpikingSiLU"] == 32
    assert by_type["MSFNode"] >= 2
    assert info["params"]["total"] > 2_000_000


def test_detect_draws_keypoints_and_matches(recording, tmp_path, capsys):
    out = tmp_path / "matches.png"
    code, text, err = run(capsys, "detect", recording, "--out", out, "--model", "ann")
    assert code == 0, err
    assert "mutual-NN matches" in text and f"wrote {out}" in err
    image = cv2.imread(str(out))
    from neurofeat.features.drawing import INLIER, MIN_WIDTH, OUTLIER

    scale = -(-MIN_WIDTH // (2 * W))
    assert image.shape[1] == 2 * W * scale >= MIN_WIDTH  # scaled up to be readable
    assert image.shape[0] > H * scale  # the caption band below the frames
    band = image[H * scale :]
    assert (band == 255).mean() > 0.8 and (band < 100).any()  # white, with black text
    colours = {tuple(int(v) for v in c) for c in image.reshape(-1, 3)}
    matched = re.search(r"(\d+) mutual-NN matches(, (\d+) RANSAC inliers)?", text)
    if matched.group(2):  # at least 8 matches: inliers and outliers in their two colours
        assert INLIER in colours
        assert (OUTLIER in colours) == (int(matched.group(3)) < int(matched.group(1)))


def test_detect_compile_gives_the_eager_keypoints(recording, tmp_path, capsys, monkeypatch):
    # --compile through torch.compile with the aot_eager backend (the graph inductor would get,
    # run by aten: seconds, not the minutes of an inductor compile, which benchmarks/fps.py
    # checks). The process-wide allocator setting is left off in the test process.
    import torch

    monkeypatch.setenv("NEUROFEAT_COMPILE_BACKEND", "aot_eager")
    monkeypatch.setattr("neurofeat.models.inference.keep_freed_memory", lambda: True)
    torch._dynamo.reset()
    texts = []
    for extra in ((), ("--compile",)):
        out = tmp_path / f"m{len(extra)}.png"
        code, text, err = run(capsys, "detect", recording, "--out", out, "--model", "ann", *extra)
        assert code == 0, err
        texts.append(text.replace(str(out), "OUT"))
    assert texts[0] == texts[1]  # the same keypoint and match counts
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] >= 1  # it did compile


def test_load_recording_reads_an_ecd_folder(tmp_path, capsys):
    seq = simulate(SimulatorConfig(width=W, height=H, duration_s=0.12, seed=2, with_depth=False))
    write_ecd_sequence(seq, tmp_path / "seq")
    rec = load_recording(tmp_path / "seq", sensor_hw=(H, W))
    assert len(rec.events) == len(seq.events)
    np.testing.assert_array_equal(rec.events.t, seq.events.t)


def exit_code(argv):
    """main()'s return code, or argparse's exit code for arguments it rejects itself."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["energy", "--resolution", "479x640"], "multiple"),
        (["energy", "--events", "/nonexistent/rec.npz"], "/nonexistent/rec.npz"),
        (["energy", "--preset", "fp64-3nm", "--resolution", "80x120"], "fp64-3nm"),
        (["firing-rates", "--model", "ann"], "no spiking neurons"),
        (["detect", "/nonexistent/seq", "--out", "x.png"], "/nonexistent/seq"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, message, recording, capsys):
    if argv[0] == "energy" and "--events" not in argv:
        argv = [*argv, "--events", str(recording)]
    assert exit_code(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err
    assert len(err.splitlines()) == 1 and err.startswith("neurofeat")


def test_bad_recording_file_names_the_file(tmp_path, capsys):
    bad = tmp_path / "broken.npz"
    np.savez(bad, t=np.arange(3), x=np.zeros(3, int))
    code, _, err = run(capsys, "energy", "--events", bad, "--model", "superevent")
    assert code == 2
    assert "broken.npz" in err and "missing field" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"garbage", "not a zip archive"),
        (None, "not a zip archive"),  # the first 300 bytes of a real recording: truncated
    ],
)
def test_damaged_recordings_are_refused_in_one_line(content, message, recording, tmp_path, capsys):
    bad = tmp_path / "damaged.npz"
    bad.write_bytes(recording.read_bytes()[:300] if content is None else content)
    assert exit_code(["energy", "--events", str(bad), "--resolution", "80x120"]) == 2
    err = capsys.readouterr().err.strip()
    assert "damaged.npz" in err and message in err and len(err.splitlines()) == 1


def test_recording_with_a_non_scalar_size_is_refused(tmp_path, capsys):
    bad = tmp_path / "sized.npz"
    z = np.zeros(3, np.int64)
    np.savez(bad, t=np.arange(3), x=z, y=z, p=z, height=np.array([80]), width=np.int64(120))
    assert exit_code(["energy", "--events", str(bad)]) == 2
    assert "'height' must be a positive integer scalar" in capsys.readouterr().err


def test_an_empty_ecd_events_file_is_refused(tmp_path, capsys):
    (tmp_path / "events.txt").write_text("")
    assert exit_code(["energy", "--events", str(tmp_path), "--resolution", "80x120"]) == 2
    assert "holds no events" in capsys.readouterr().err


def test_output_paths_are_checked_before_any_work(recording, tmp_path, capsys):
    argv = ["energy", "--events", str(recording), "--resolution", "80x120"]
    assert exit_code([*argv, "--out", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert exit_code([*argv, "--plot", str(tmp_path / "missing" / "p.png")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert exit_code(["detect", str(recording), "--out", str(tmp_path / "m.gif")]) == 2
    assert ".png, .jpg or .jpeg" in capsys.readouterr().err


def test_sram_bills_memory_traffic(recording, capsys):
    argv = ["energy", "--model", "superevent", "--events", str(recording), "--resolution",
            "80x120", "--format", "json"]  # fmt: skip
    assert main(argv) == 0
    plain = json.loads(capsys.readouterr().out)
    assert main([*argv, "--sram", "32KB"]) == 0
    billed = json.loads(capsys.readouterr().out)
    memory_pj = billed["totals"]["energy_pj_by_category"]["memory"]
    assert memory_pj > 0
    assert billed["totals"]["energy_pj"] == pytest.approx(plain["totals"]["energy_pj"] + memory_pj)


def test_detect_writes_jpeg_when_asked(recording, tmp_path, capsys):
    out = tmp_path / "matches.jpg"
    assert main(["detect", str(recording), "--out", str(out), "--model", "superevent"]) == 0
    assert out.read_bytes()[:3] == b"\xff\xd8\xff"  # JPEG magic, not PNG bytes


def test_firing_rates_markdown_is_a_table(recording, capsys):
    argv = ["firing-rates", "--events", str(recording), "--resolution", "80x120"]
    assert main([*argv, "--format", "markdown"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("| name |") and lines[1].startswith("|---|")
    assert len(lines) >= 2 + 40


def test_energy_recipe_all_reconciles_every_recipe_with_the_compared_model(recording, capsys):
    argv = ["energy", "--model", "snn", "--events", recording, "--resolution", "80x120",
            "--recipe", "all", "--compare", "ann"]  # fmt: skip
    code, out, err = run(capsys, *argv, "--format", "json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["recipe"] == "all"
    rows = {r["recipe"]: r for r in doc["reconciliation"]}
    assert list(rows) == ["operator", "rate", "all-ac", "neurobench", "spikingjelly"]
    for r in rows.values():
        assert r["ratio"] == pytest.approx(r["energy_mj_snn"] / r["energy_mj_ann"])
    assert rows["operator"]["energy_mj_snn"] == pytest.approx(doc["totals"]["energy_mj"])
    assert rows["rate"]["include"] == rows["all-ac"]["include"] == "linear"
    # SpikingJelly bills the SNN's multi-level counts as dense MACs, as for the ANN
    assert rows["spikingjelly"]["ratio"] == pytest.approx(1.0)
    code, out, err = run(capsys, *argv)
    assert code == 0, err
    lines = out.splitlines()
    at = next(i for i, line in enumerate(lines) if "billed by each recipe" in line)
    assert at == 2  # after the two provenance lines (--verbose: the full provenance)
    assert [line.split()[0] for line in lines[at + 2 : at + 7]] == [
        "operator", "rate", "all-ac", "neurobench", "spikingjelly",
    ]  # fmt: skip


def test_energy_recipe_and_include_reach_the_json(recording, capsys):
    code, out, err = run(
        capsys, "energy", "--model", "ann", "--events", recording, "--resolution", "80x120",
        "--recipe", "rate", "--format", "json",
    )  # fmt: skip
    assert code == 0, err
    doc = json.loads(out)
    assert doc["recipe"] == "rate" and doc["include"] == ["linear"]
    assert doc["unknown_ops"] == []
    code, out, err = run(
        capsys, "energy", "--model", "superevent", "--events", recording, "--resolution",
        "80x120", "--include", "linear", "--format", "json",
    )  # fmt: skip
    assert code == 0, err
    doc = json.loads(out)
    assert doc["include"] == ["linear"] and doc["recipe"] == "operator"
    linear = [op for op in doc["ops"] if op["category"] == "linear"]
    macs = sum(op["macs"] for op in linear)
    bias_adds = sum(op["bias_adds"] for op in linear)
    assert doc["totals"]["energy_pj"] == pytest.approx(4.6 * macs + 0.9 * bias_adds, rel=1e-9)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--recipe", "spikformer"], "invalid choice: 'spikformer'"),
        (["--include", "linear,flops"], "--include 'linear,flops': unknown category 'flops'"),
        (["--spike-inputs", "ternary"], "invalid choice: 'ternary'"),
    ],
)
def test_energy_bad_recipe_include_or_spike_rule_is_one_line_exit_2(
    recording, capsys, extra, message
):
    argv = ["energy", "--model", "ann", "--events", recording, "--resolution", "80x120", *extra]
    code = exit_code([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert code == 2
    assert message in err and len(err.strip().splitlines()) == 1
    assert out == ""


def test_cli_recipe_choices_are_the_library_recipes_readings_and_all():
    import energy
    from neurofeat.app.cli import RECIPE_CHOICES, SPIKE_DETECTION_CHOICES

    assert RECIPE_CHOICES == (*energy.RECIPES, *energy.READINGS, "all")
    assert SPIKE_DETECTION_CHOICES == energy.SPIKE_DETECTION


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["detect", "EVENTS", "--out", "x.png", "--t0", "inf"], "expected a finite number"),
        (["detect", "EVENTS", "--out", "x.png", "--t1", "nan"], "expected a finite number"),
        (["energy", "--plot", "x.xyz"], "unknown picture format '.xyz'"),
        (["energy", "--seed", str(2**70), "--weights", "random"], "expected a seed below 2**63"),
        (["train", "--out", "r", "--simulate", "1", "--sim-duration", "inf"], "a finite number"),
        (["train", "--out", "r", "--simulate", "1", "--sim-duration", "0"], "seconds > 0"),
    ],
)
def test_bad_times_seeds_and_plot_formats_are_refused_before_any_work(
    argv, message, recording, tmp_path, capsys, monkeypatch
):
    # issue 16, item 7: these were a traceback (inf), a torch message (seed) or a matplotlib
    # error after the whole computation (--plot x.xyz)
    monkeypatch.chdir(tmp_path)
    argv = [str(recording) if a == "EVENTS" else a for a in argv]
    assert exit_code(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())


def test_energy_on_an_ecd_events_txt_reads_only_the_windows_the_surfaces_need(tmp_path, capsys):
    # issue 16, item 5: the whole file was read into memory (12.9 GB RSS on a 2 GB file)
    import argparse

    from neurofeat.app.inputs import recording as command_recording
    from neurofeat.data import ECDSequence

    seq = simulate(SimulatorConfig(width=W, height=H, duration_s=0.6, seed=5, with_depth=False))
    root = write_ecd_sequence(seq, tmp_path / "ecd")
    events = root / "events.txt"
    args = argparse.Namespace(events=str(events), sensor_size=(H, W), calibration_samples=2)
    windowed = command_recording(args)
    full = load_recording(events, sensor_hw=(H, W))
    assert windowed.spans_us is not None and len(windowed.events) < 0.8 * len(full.events)
    assert windowed.t_range_us == full.t_range_us
    assert ECDSequence(root, height=H, width=W).scan().events == len(full.events)
    for t in (*windowed.calibration_times(2), windowed.t_range_us[1]):
        assert np.array_equal(windowed.surface(t), full.surface(t))
    for source in (events, root):  # the file or its folder
        out = tmp_path / f"{source.name}.json"
        code, _, err = run(
            capsys, "energy", "--model", "snn", "--events", source, "--sensor-size", f"{H}x{W}",
            "--resolution", f"{H}x{W}", "--format", "json", "--out", out,
        )  # fmt: skip
        assert code == 0, err
    a, b = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("events.txt", "ecd"))
    assert a["totals"] == b["totals"] and a["totals"]["synops"] > 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["detect", "EVENTS", "--out", "x.png", "--top-k", "0"],
         "argument --top-k: expected a positive integer, got 0"),
        (["energy", "--preset", "bogus"],
         "--preset bogus: not a cost preset; expected one of fp16, fp16-45nm"),
        (["energy", "--resolution", "-40x80"], "argument --resolution: resolution '-40x80'"),
    ],
)  # fmt: skip
def test_messages_name_the_option_as_typed_with_its_value(argv, message, recording, capsys):
    # issue 26, item 9: these said top_k, costs='bogus' and "expected one argument"
    argv = [str(recording) if a == "EVENTS" else a for a in argv]
    assert exit_code(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_version_prints_the_package_version(capsys):
    # issue 27: it answered that a COMMAND is required
    import neurofeat

    assert exit_code(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"neurofeat {neurofeat.__version__}"
