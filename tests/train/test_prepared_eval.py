"""`eval --protocol matches`: match quality against SuperGlue's pseudo ground truth on prepared
data. Scenes of known epipolar geometry (a sideways camera translation: epipolar lines are the
image rows) make the shares checkable by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from neurofeat.app.cli import main
from neurofeat.data.prepared import PreparedSequence
from neurofeat.evaluation.config import MatchesConfig
from neurofeat.evaluation.matches import (
    evaluate_prepared,
    fit_fundamental,
    sampson_distance,
    score_matches,
)
from neurofeat.models import load_model

from ..prepared_layout import lateral_scene, save_sg_matches, save_time_surface

IDS = ("00000010", "00000011", "00000012")


def _blocks(h: int, w: int, seed: int) -> np.ndarray:
    """A sparse scene of bright blocks ``[h, w]`` (corners for ORB and the networks)."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for _ in range(40):
        x, y, s = rng.integers(0, w), rng.integers(0, h), rng.integers(2, 6)
        img[max(0, y - s) : y + s, max(0, x - s) : x + s] = rng.uniform(0.3, 1.0)
    return img


def _write_shifted(folder, shift, h=80, w=120, few_matches_pair=False, n=30):
    """Surface 1 is surface 0 moved by ``shift`` (dx, dy) px; SuperGlue's ``n`` matches follow
    the sideways-translation geometry. ``few_matches_pair`` adds a pair with 5 matches."""
    for sub in ("time_surfaces", "sg_matches"):
        (folder / sub).mkdir(parents=True)
    base = _blocks(h + 20, w + 20, 1)
    dx, dy = shift
    views = (base[10 : 10 + h, 10 : 10 + w], base[10 - dy : 10 - dy + h, 10 - dx : 10 - dx + w])
    for image_id, img in zip(IDS, views + views[1:], strict=True):
        surface = img[:, :, None] * np.linspace(0.5, 0.95, 10)[None, None]
        save_time_surface(folder / "time_surfaces" / f"{image_id}.npz", surface)
    x0, x1 = lateral_scene(n, h, w, seed=3)
    save_sg_matches(folder / "sg_matches" / f"{IDS[0]}_{IDS[1]}.npz", x0, x1, np.arange(n),
                    IDS[0], IDS[1])  # fmt: skip
    if few_matches_pair:
        save_sg_matches(folder / "sg_matches" / f"{IDS[1]}_{IDS[2]}.npz", x0[:5], x1[:5],
                        np.arange(5), IDS[1], IDS[2])  # fmt: skip
    return folder


@pytest.fixture(scope="module")
def lateral(tmp_path_factory):
    folder = _write_shifted(tmp_path_factory.mktemp("lateral") / "seq", (6, 0))
    return PreparedSequence(folder)


@pytest.fixture(scope="module")
def ann():
    return load_model("ann")


def test_superglue_matches_score_100_percent_and_moved_ones_fail(lateral):
    sg = lateral.matches(IDS[0], IDS[1])
    f, status = fit_fundamental(sg)
    assert status == "ok"
    # the fit is the true F of a sideways translation, x1^T F x0 ∝ y1 - y0, up to scale
    f_true = np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    f_unit = f / np.linalg.norm(f) * np.sign(f[2, 1])
    np.testing.assert_allclose(f_unit, f_true / np.sqrt(2), atol=1e-6)
    x0, x1 = sg.keypoints0, sg.keypoints1
    assert score_matches(x0, x1, sg, f) == {"matches": 30, "epipolar_consistent": 30,
                                            "agreeing": 30}  # fmt: skip
    down = x1 + [0, 5]  # off the epipolar line, off SuperGlue's point
    assert score_matches(x0, down, sg, f) == {"matches": 30, "epipolar_consistent": 0,
                                              "agreeing": 0}  # fmt: skip
    along = x1 + [5, 0]  # on the epipolar line, but not SuperGlue's point
    assert score_matches(x0, along, sg, f) == {"matches": 30, "epipolar_consistent": 30,
                                               "agreeing": 0}  # fmt: skip
    near = x1 + [2, 2]  # 2.83 px from SuperGlue's point: agrees (< 3 px); Sampson 1.41 px
    assert score_matches(x0, near, sg, f)["agreeing"] == 30
    # Sampson distance of a vertical offset d under horizontal epipolar lines: |d| / sqrt(2)
    for d, consistent in ((2.5, 30), (3.0, 0)):
        moved = x1 + [0, d]
        np.testing.assert_allclose(sampson_distance(f, x0, moved), d / np.sqrt(2), rtol=1e-5)
        assert score_matches(x0, moved, sg, f)["epipolar_consistent"] == consistent


def test_too_few_or_degenerate_superglue_matches_give_no_f(tmp_path):
    x0, x1 = lateral_scene(10, 80, 120, seed=1)
    save_sg_matches(tmp_path / "a_b.npz", x0[:7], x1[:7], np.arange(7), "a", "b")
    save_sg_matches(tmp_path / "c_d.npz", np.tile(x0[:1], (10, 1)), np.tile(x1[:1], (10, 1)),
                    np.arange(10), "c", "d")  # fmt: skip
    from neurofeat.data.prepared import read_sg_matches

    assert fit_fundamental(read_sg_matches(tmp_path / "a_b.npz")) == (None, "few_sg_matches")
    assert fit_fundamental(read_sg_matches(tmp_path / "c_d.npz")) == (None, "ransac_failed")


def test_networks_and_orb_on_a_sideways_shift_fit_the_epipolar_geometry(tmp_path, lateral, ann):
    """Surface 1 = surface 0 moved 6 px along the rows: correct matches lie on the epipolar
    lines (rows); moved 6 px down instead, they do not."""
    down = PreparedSequence(_write_shifted(tmp_path / "down", (0, 6), few_matches_pair=True))
    cfg = MatchesConfig(methods=("ann", "orb"))
    along = evaluate_prepared([lateral], cfg, {"ann": ann})
    across = evaluate_prepared([down], cfg, {"ann": ann})
    share = {r["method"]: r["epipolar_share"] for _, r in along.summary.iterrows()}
    assert share["ann"] >= 0.7 and share["orb"] >= 0.7, share
    ann_down = across.summary.set_index("method").loc["ann"]
    assert ann_down["epipolar_share"] <= 0.3
    # the 5-match pair has no F: it counts for matches and agreement, not for the epipolar share
    rows = across.pairs[across.pairs["method"] == "ann"]
    assert rows["f_status"].tolist() == ["ok", "few_sg_matches"]
    assert np.isnan(rows["epipolar_share"].iloc[1]) and ann_down["pairs_without_f"] == 1
    ok = rows.iloc[0]
    assert ann_down["epipolar_share"] == ok["epipolar_consistent"] / ok["matches"]
    assert ann_down["agreement_share"] == rows["agreeing"].sum() / rows["matches"].sum()
    assert ann_down["total_matches"] == rows["matches"].sum() > 0
    assert (rows["keypoints0"] <= 60).all()  # top-k = max(80, 120) / 2, as in the pose protocol
    assert "1 of 2 pairs have no F (1 with < 8 SuperGlue matches, 0 where RANSAC found none)" in (
        across.format_table()
    )


def test_eval_command_scores_ann_snn_orb_and_writes_json(tmp_path, capsys):
    root = tmp_path / "data"
    seq = _write_shifted(root / "test" / "ddd20" / "rec1", (6, 0), h=40, w=80, n=12)
    _write_shifted(root / "train" / "mvsec" / "other", (6, 0), h=40, w=80, n=12)
    out = tmp_path / "m.json"
    code = main(["eval", str(root), "--protocol", "matches", "--json", str(out),
                 "--calibration-samples", "1"])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 0, captured.err
    lines = captured.out.splitlines()
    assert lines[0].split() == ["method", "epipolar", "agree", "matches", "pairs", "no", "F"]
    assert [line.split()[0] for line in lines[1:4]] == ["ann", "snn", "orb"]
    assert "1 prepared sequence(s)" in captured.err  # test/ only, not train/
    assert "ann weights: trained weights shipped with neurofeat" in captured.err
    doc = json.loads(out.read_text())
    assert [r["method"] for r in doc["summary"]] == ["ann", "snn", "orb"]
    assert {r["sequence"] for r in doc["pairs"]} == {seq.name}
    assert doc["config"]["sampson_threshold_px"] == 2.0 and doc["config"]["agreement_px"] == 3.0
    for r in doc["pairs"]:
        assert r["sg_matches"] == 12 and r["f_status"] == "ok"
        assert 0 <= r["agreeing"] <= r["matches"] and 0 <= r["epipolar_consistent"] <= r["matches"]


def test_eval_matches_bad_input_is_one_line_exit_2(tmp_path, capsys):
    def run(*argv):
        code = main(["eval", *map(str, argv)])
        err = capsys.readouterr().err.strip()
        assert code == 2 and err.count("\n") == 0, err
        return err

    (tmp_path / "empty").mkdir()
    assert "no SuperEvent prepared sequence" in run(tmp_path / "empty", "--protocol", "matches")
    seq = _write_shifted(tmp_path / "seq", (6, 0), h=40, w=80, n=12)
    assert "use --protocol matches" not in run(tmp_path / "empty")
    assert "evaluate it with --protocol matches" in run(seq)
    assert "--plot: pose protocol only" in run(seq, "--protocol", "matches", "--plot", "p.png")
    assert "oracle needs ground-truth depth" in run(seq, "--protocol", "matches", "--methods",
                                                     "oracle")  # fmt: skip
    (seq / "sg_matches" / f"{IDS[0]}_{IDS[1]}.npz").write_bytes(b"not a zip")
    err = run(seq, "--protocol", "matches", "--methods", "orb")
    assert f"sg_matches/{IDS[0]}_{IDS[1]}.npz: not an .npz archive" in err
    (seq / "sg_matches" / f"{IDS[0]}_{IDS[1]}.npz").unlink()
    assert "sg_matches: no <id0>_<id1>.npz file" in run(seq, "--protocol", "matches")
    save_sg_matches(seq / "sg_matches" / "00000010_00000099.npz", np.zeros((8, 2)),
                    np.zeros((8, 2)), np.arange(8), "00000010", "00000099")  # fmt: skip
    assert "pair 00000010_00000099 needs" in run(seq, "--protocol", "matches")
