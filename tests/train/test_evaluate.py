"""End-to-end pose evaluation on a simulated ECD-layout sequence, and the CLI handlers."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from neurofeat.app.cli_eval import register
from neurofeat.app.cli_train import register as register_train
from neurofeat.data import ECDSequence
from neurofeat.evaluation.sequences import EvalConfig, evaluate_sequences, load_eval_models
from neurofeat.input.mcts import mcts, surfaces_at_times

# Perfect correspondences fit several near-degenerate essential matrices within 1 px, so
# RANSAC at ECD's 1 px may keep a wrong one; 0.1 px singles out the true one. max_depth_ratio:
# simulated baselines are a few cm in front of 2-9 m depth (OpenCV's default 50 fails them).
ORACLE = dict(
    thresholds_deg=(1.0, 2.0, 3.0), require_all_thresholds=False, max_pairs_per_sequence=3,
    ransac_threshold_px=0.1, max_depth_ratio=1e4,
)  # fmt: skip


def _cli(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="neurofeat")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    register_train(sub)
    return parser.parse_args(argv)


def test_ground_truth_matches_give_near_zero_pose_error(ecd_sequence_dir, tmp_path):
    cfg = EvalConfig(methods=("oracle", "orb", "ann"), **ORACLE)
    result = evaluate_sequences([ecd_sequence_dir], cfg, load_eval_models(cfg.methods))
    oracle = result.pairs[result.pairs["method"] == "oracle"]
    assert len(oracle) == 3
    assert oracle["rotation_error_deg"].max() < 1e-3
    assert (oracle["inlier_ratio"] > 0.95).all() and oracle["gt_angle_deg"].min() >= 1.0
    summary = result.summary.set_index("method")
    assert summary.loc["oracle", "auc@5"] > 0.999
    assert list(summary.index) == ["oracle", "orb", "ann"]
    for method in ("orb", "ann"):  # same pairs, scored by the same protocol
        rows = result.pairs[result.pairs["method"] == method]
        assert rows[["ref", "query"]].values.tolist() == oracle[["ref", "query"]].values.tolist()
        assert np.isfinite(rows["rotation_error_deg"]).all()
    doc = json.loads(result.write_json(tmp_path / "eval.json").read_text())
    assert {r["method"] for r in doc["summary"]} == {"oracle", "orb", "ann"}
    assert len(doc["pairs"]) == 9
    assert result.plot(tmp_path / "recall.png").read_bytes()[:4] == b"\x89PNG"


def test_streamed_surfaces_equal_the_batch_mcts(ecd_sequence_dir):
    seq = ECDSequence(ecd_sequence_dir)
    events = seq.read_events()
    times = [150_000, 150_000 + 1, 333_333, int(events.t[-1]) + 5]
    for chunk_events in (997, 50_000):
        got = dict(surfaces_at_times(seq.iter_events(chunk_events), times, 180, 240))
        for t in times:
            sel = events.t <= t
            ref = mcts(events.t[sel], events.x[sel], events.y[sel], events.p[sel],
                       height=180, width=240, time_unit="us", t_ref=t)  # fmt: skip
            assert np.array_equal(got[t], ref)


def test_eval_command_writes_table_json_and_plot(ecd_sequence_dir, tmp_path, capsys):
    args = _cli([
        "eval", str(ecd_sequence_dir), "--methods", "oracle,sift", "--thresholds", "1:2",
        "--partial-thresholds", "--max-pairs", "2", "--ransac-threshold", "0.1",
        "--max-depth-ratio", "1e4", "--format", "json", "--out", str(tmp_path / "r.json"),
        "--plot", str(tmp_path / "r.png"),
    ])  # fmt: skip
    args.func(args)
    assert capsys.readouterr().out == ""  # the report went to --out
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["schema"] == "neurofeat.report/1" and doc["command"] == "eval"
    assert doc["config"]["methods"] == ["oracle", "sift"] and doc["models"] == {}
    assert (tmp_path / "r.png").is_file()
    args = _cli([
        "eval", str(ecd_sequence_dir), "--methods", "oracle,sift", "--thresholds", "1:2",
        "--partial-thresholds", "--max-pairs", "2", "--ransac-threshold", "0.1",
        "--max-depth-ratio", "1e4", "--out", str(tmp_path / "r.txt"),
    ])  # fmt: skip
    args.func(args)
    table = (tmp_path / "r.txt").read_text()
    assert table.splitlines()[0].split()[:4] == ["method", "AUC@5", "AUC@10", "AUC@20"]
    assert "oracle" in table and "sift" in table


def test_eval_refuses_a_folder_as_json_before_evaluating(ecd_sequence_dir, tmp_path, capsys):
    # issue 16, item 7: it failed only after the whole evaluation, naming a temporary file
    from neurofeat.app.cli import main

    argv = ["eval", str(ecd_sequence_dir), "--methods", "oracle", "--thresholds", "1:2",
            "--partial-thresholds", "--max-pairs", "2", "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"cannot write {tmp_path}: it is a directory" in err
    assert list(tmp_path.iterdir()) == []


def test_eval_refuses_bad_methods_files_and_missing_models(ecd_sequence_dir, tmp_path):
    with pytest.raises(ValueError, match="unknown"):
        args = _cli(["eval", str(ecd_sequence_dir), "--methods", "orb,superpoint"])
        args.func(args)
    with pytest.raises(FileNotFoundError, match="not found"):
        args = _cli(["eval", str(tmp_path / "nope"), "--methods", "orb"])
        args.func(args)
    with pytest.raises(ValueError, match="no model given"):
        evaluate_sequences([ecd_sequence_dir], EvalConfig(methods=("ann",)))
    with pytest.raises(ValueError, match="no pose pairs"):
        evaluate_sequences([ecd_sequence_dir], EvalConfig(methods=("orb",)))  # needs 1..45 deg


def test_train_command_trains_on_a_simulated_sequence_and_resumes(tmp_path, capsys):
    base = ["train", "--out", str(tmp_path / "run"), "--simulate", "1", "--sim-duration", "0.12",
            "--model", "superevent", "--batch-size", "1", "--resolution", "40x80",
            "--max-steps-per-epoch", "1", "--no-progress"]  # fmt: skip
    args = _cli(base + ["--epochs", "1"])
    args.func(args)
    assert "1 epochs" in capsys.readouterr().out
    assert (tmp_path / "run" / "labels" / "sim_100" / "matches").is_dir()
    args = _cli(base + ["--epochs", "2", "--resume", "--tensorboard"])
    other = _cli(base + ["--epochs", "2", "--resume", "--val-pairs", "1"])
    with pytest.raises(ValueError, match="val_pairs: checkpoint 0, now 1"):  # other data
        other.func(other)
    args.func(args)
    assert "2 epochs" in capsys.readouterr().out
    run = tmp_path / "run"
    assert len((run / "log.csv").read_text().strip().splitlines()) == 3
    # the live log: every step once, across the resume, as log.csv records them
    assert (run / "steps.csv").read_text() == (run / "log.csv").read_text()
    pytest.importorskip("tensorboard", reason="tensorboard is an extra (.[tensorboard])")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run / "tensorboard"))
    events.Reload()
    assert [e.step for e in events.Scalars("step/total")] == [2]  # the resumed run's step
    assert "epoch/total" in events.Tags()["scalars"]


def test_train_command_refuses_missing_inputs(tmp_path):
    with pytest.raises(ValueError, match="nothing to train on"):
        args = _cli(["train", "--out", str(tmp_path)])
        args.func(args)
    with pytest.raises(ValueError, match="not a recognised sequence folder"):
        args = _cli(["train", "--out", str(tmp_path), str(tmp_path)])
        args.func(args)
    with pytest.raises(SystemExit):
        _cli(["train", "--out", str(tmp_path), "--resolution", "big"])


def test_eval_command_scores_the_shipped_weights_by_default(ecd_sequence_dir, capsys):
    from neurofeat.models import build_model, load_checkpoint, shipped_weights_path

    protocol = ["--thresholds", "1:2", "--partial-thresholds", "--max-pairs", "1"]
    args = _cli(["eval", str(ecd_sequence_dir), "--methods", "ann", *protocol, "--format", "json"])
    args.func(args)
    captured = capsys.readouterr()
    assert "ann weights: trained weights shipped with neurofeat" in captured.err
    doc = json.loads(captured.out)
    by_default = doc["summary"]
    assert doc["models"]["ann"]["weights"]["source"] == "shipped"
    cfg = EvalConfig(methods=("ann",), thresholds_deg=(1.0, 2.0), require_all_thresholds=False,
                     max_pairs_per_sequence=1)  # fmt: skip
    shipped = {"ann": load_checkpoint(shipped_weights_path()).model}
    expected = evaluate_sequences([ecd_sequence_dir], cfg, shipped).to_dict()["summary"]
    assert by_default == json.loads(json.dumps(expected))
    random = {"ann": build_model("ann", seed=0)}  # what `neurofeat eval` used to score
    assert evaluate_sequences([ecd_sequence_dir], cfg, random).to_dict()["summary"] != expected


@pytest.mark.parametrize(
    ("extra", "message"),
    [(["--model", "ann", "--teacher", "shipped"], "--teacher shipped distils an SNN; --model ann"),
     (["--distill-weight", "5"], "--distill-weight 5 weighs labels against a teacher"),
     (["--finetune", "snn", "--spike-penalty", "-1"], "--spike-penalty must be a finite number"),
     (["--finetune", "snn", "--model", "superevent"], "--finetune snn and --model superevent")],
)  # fmt: skip
def test_contradicting_fine_tune_options_end_in_one_line_naming_both(tmp_path, capsys, extra,
                                                                     message):  # fmt: skip
    from neurofeat.app.cli import main

    out = tmp_path / "run"
    assert main(["train", "--out", str(out), "--simulate", "1", *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err
    assert not out.exists()  # refused before any simulation or labelling


def test_eval_gated_scores_the_gated_network(ecd_sequence_dir, capsys):
    protocol = ["--thresholds", "1:2", "--partial-thresholds", "--max-pairs", "1"]
    args = _cli(["eval", str(ecd_sequence_dir), "--methods", "ann", *protocol, "--format", "json",
                 "--gated"])  # fmt: skip
    args.func(args)
    doc = json.loads(capsys.readouterr().out)
    from neurofeat.evaluation.sequences import load_eval_models

    loaded = load_eval_models(("ann", "orb"), gated=True)
    assert loaded["ann"].model.gated and doc["summary"][0]["method"] == "ann"
    cfg = EvalConfig(methods=("ann",), thresholds_deg=(1.0, 2.0), require_all_thresholds=False,
                     max_pairs_per_sequence=1)  # fmt: skip
    gated = evaluate_sequences([ecd_sequence_dir], cfg, {"ann": loaded["ann"].model})
    assert doc["summary"] == json.loads(json.dumps(gated.to_dict()["summary"]))
