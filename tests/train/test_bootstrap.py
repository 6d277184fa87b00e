"""Paired-bootstrap intervals of pose AUCs (issue 25): the statistics, and eval --bootstrap."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pandas as pd
import pytest

from neurofeat.evaluation.bootstrap import bootstrap_auc
from neurofeat.evaluation.pose import pose_auc


def _pairs(errors: dict[str, np.ndarray]) -> pd.DataFrame:
    rows = []
    for m, errs in errors.items():
        for i, e in enumerate(errs):
            rows.append({"sequence": f"s{i % 3}", "method": m, "ref": i, "query": i + 1,
                         "rotation_error_deg": float(e)})  # fmt: skip
    return pd.DataFrame(rows)


def test_identical_methods_differ_by_exactly_zero_in_every_draw():
    errs = np.random.default_rng(0).exponential(4.0, 200)
    table = bootstrap_auc(_pairs({"ann": errs, "snn": errs.copy()}), n=300, reference="ann")
    snn = table.set_index("method").loc["snn"]
    for t in ("5", "10", "20"):
        assert snn[f"diff@{t}"] == snn[f"diff@{t}_lo"] == snn[f"diff@{t}_hi"] == 0.0
        assert snn[f"auc@{t}_lo"] < snn[f"auc@{t}"] < snn[f"auc@{t}_hi"]


def test_the_interval_is_the_percentile_interval_of_paired_draws():
    rng = np.random.default_rng(1)
    a = rng.exponential(4.0, 120)
    b = a * rng.uniform(0.9, 1.3, 120)  # b a little worse on most pairs, paired with a
    table = bootstrap_auc(_pairs({"ann": a, "snn": b}), n=500, seed=7, reference="ann")
    # an independent computation of the same draws
    draw = np.random.default_rng(7)
    diffs = []
    for _ in range(500):
        idx = draw.integers(0, 120, 120)
        diffs.append(pose_auc(b[idx])[5.0] - pose_auc(a[idx])[5.0])
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    snn = table.set_index("method").loc["snn"]
    assert snn["diff@5"] == pytest.approx(pose_auc(b)[5.0] - pose_auc(a)[5.0])
    assert (snn["diff@5_lo"], snn["diff@5_hi"]) == pytest.approx((lo, hi))
    assert snn["diff@5_hi"] < 0  # paired: the worse method is told apart
    # its own interval is much wider than the paired difference's
    width = snn["auc@5_hi"] - snn["auc@5_lo"]
    assert width > 2 * (snn["diff@5_hi"] - snn["diff@5_lo"])


def test_a_pair_is_resampled_with_all_its_ransac_draws():
    rng = np.random.default_rng(3)
    a = rng.exponential(4.0, (80, 3))  # [pair, draw]
    b = a * rng.uniform(0.8, 1.4, (80, 3))
    rows = [{"sequence": "s", "method": m, "ref": i, "query": i + 1, "ransac_draw": d,
             "rotation_error_deg": float(e[i, d])}
            for m, e in (("ann", a), ("snn", b)) for d in (2, 0, 1) for i in range(80)]  # fmt: skip
    table = bootstrap_auc(pd.DataFrame(rows), n=200, seed=4, reference="ann")

    def auc(e):  # the mean of the draws' AUCs
        return np.mean([pose_auc(e[:, d])[5.0] for d in range(3)])

    draw = np.random.default_rng(4)
    diffs = []
    for _ in range(200):
        idx = draw.integers(0, 80, 80)
        diffs.append(auc(b[idx]) - auc(a[idx]))
    snn = table.set_index("method").loc["snn"]
    assert snn["pairs"] == 80
    assert snn["auc@5"] == pytest.approx(auc(b)) and snn["diff@5"] == pytest.approx(auc(b) - auc(a))
    assert (snn["diff@5_lo"], snn["diff@5_hi"]) == pytest.approx(np.percentile(diffs, [2.5, 97.5]))


def test_bad_bootstrap_input_names_the_problem():
    p = _pairs({"ann": np.ones(10), "snn": np.ones(10)})
    with pytest.raises(ValueError, match="reference='orb'"):
        bootstrap_auc(p, n=10, reference="orb")
    with pytest.raises(ValueError, match="n=0"):
        bootstrap_auc(p, n=0)
    with pytest.raises(ValueError, match="not scored on the same pairs"):
        bootstrap_auc(p.iloc[:-1], n=10)


def _cli(argv: list[str]) -> argparse.Namespace:
    from neurofeat.app.cli_eval import register

    parser = argparse.ArgumentParser(prog="neurofeat")
    register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)


def test_eval_bootstrap_reaches_the_table_and_the_json(ecd_sequence_dir, tmp_path, capsys):
    args = _cli([
        "eval", str(ecd_sequence_dir), "--methods", "oracle,sift", "--thresholds", "1:2",
        "--partial-thresholds", "--max-pairs", "3", "--ransac-threshold", "0.1",
        "--max-depth-ratio", "1e4", "--bootstrap", "200", "--reference", "oracle",
        "--json", str(tmp_path / "r.json"),
    ])  # fmt: skip
    args.func(args)
    out = capsys.readouterr().out
    assert "paired bootstrap over" in out and "- oracle @5" in out
    doc = json.loads((tmp_path / "r.json").read_text())
    rows = {r["method"]: r for r in doc["bootstrap"]["rows"]}
    assert doc["bootstrap"]["draws"] == 200 and doc["bootstrap"]["reference"] == "oracle"
    assert rows["oracle"]["diff@5"] == 0.0
    assert rows["sift"]["auc@5_lo"] <= rows["sift"]["auc@5"] <= rows["sift"]["auc@5_hi"]


def test_eval_refuses_a_reference_that_is_not_scored(ecd_sequence_dir, capsys):
    from neurofeat.app.cli import main

    argv = ["eval", str(ecd_sequence_dir), "--methods", "oracle", "--bootstrap", "10",
            "--reference", "ann"]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--reference ann: not one of the methods" in err
