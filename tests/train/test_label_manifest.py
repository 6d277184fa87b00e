"""Training labels are never partial or stale: the manifest written last decides (issue 16, 2)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from neurofeat.data import LabelStore, SimulatorConfig, simulate
from neurofeat.data.labels import MANIFEST, KeypointLabels, MatchLabels
from neurofeat.training.dataset import SequenceSource, label_identity, label_source
from neurofeat.training.runlock import RunLockedError, run_lock


def _source(duration: float, seed: int = 3, name: str = "s") -> SequenceSource:
    cfg = SimulatorConfig(width=160, height=120, duration_s=duration, seed=seed)
    return SequenceSource.from_simulated(simulate(cfg), name=name)


def _files(store: LabelStore) -> tuple:
    return store.keypoint_frames(), store.match_pairs(), store.semantic_frames()


def test_labels_of_other_settings_are_relabelled_and_equal_ones_are_kept(tmp_path):
    short, longer = _source(0.12), _source(0.3)
    store = LabelStore(tmp_path / "s")
    assert label_source(longer, store)  # 0.3 s: more frames and pairs
    assert label_source(longer, store) == {}  # same identity, same files: kept
    assert label_source(_source(0.3, name="renamed"), store) == {}  # the name is not identity
    assert label_source(short, store)  # other simulator settings: relabelled, not reused
    fresh = LabelStore(tmp_path / "fresh")
    label_source(short, fresh)
    assert _files(store) == _files(fresh)  # nothing left over from the longer sequence
    doc = json.loads((store.root / MANIFEST).read_text())
    assert (
        doc["complete"]
        and doc["source_sha256"] == label_identity(short, _labeller())["source_sha256"]
    )
    (store.root / "matches" / "00000000_00000001.npz").unlink()  # a file went missing
    assert label_source(short, store) and _files(store) == _files(fresh)


def _labeller():
    from neurofeat.data import ClassicalLabeller

    return ClassicalLabeller()


def test_a_labelling_killed_halfway_is_redone_in_full(tmp_path):
    root = tmp_path / "s"
    code = textwrap.dedent(
        f"""
        from neurofeat.data import LabelStore, SimulatorConfig, simulate
        from neurofeat.training.dataset import SequenceSource, label_source
        cfg = SimulatorConfig(width=160, height=120, duration_s=0.5, seed=3)
        source = SequenceSource.from_simulated(simulate(cfg), name="s")
        print("labelling", flush=True)
        label_source(source, LabelStore({str(root)!r}))
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "labelling"
    deadline = time.monotonic() + 120
    while not list((root / "keypoints").glob("*.npz")) and time.monotonic() < deadline:
        time.sleep(0.005)
    proc.kill()
    proc.wait()
    store = LabelStore(root)
    partial = _files(store)
    assert json.loads((root / MANIFEST).read_text())["complete"] is False
    assert label_source(_source(0.5), store)  # relabelled, not trained on partial labels
    fresh = LabelStore(tmp_path / "fresh")
    label_source(_source(0.5), fresh)
    assert _files(store) == _files(fresh) and len(_files(store)[1]) > len(partial[1])


def test_labels_made_elsewhere_are_used_as_they_are_and_overwrite_relabels(tmp_path):
    store = LabelStore(tmp_path / "mine")
    store.save_keypoints(0, KeypointLabels(np.array([[5.0, 6.0]])))
    xy = np.array([[5.0, 6.0]])
    store.save_matches(MatchLabels(0, 1, xy, xy + 1))
    assert label_source(_source(0.12), store) == {}  # the plug-in file interface still works
    assert _files(store) == ([0], [(0, 1)], []) and store.read_manifest() is None
    assert label_source(_source(0.12), store, overwrite=True)
    assert store.read_manifest()["complete"]


def test_a_second_labelling_run_waits_for_the_first_and_reuses_its_labels(tmp_path):
    import threading

    store = LabelStore(tmp_path / "s")
    code = textwrap.dedent(
        f"""
        import sys
        from neurofeat.data import LabelStore, SimulatorConfig, simulate
        from neurofeat.training.dataset import SequenceSource, label_source
        from neurofeat.training.runlock import run_lock
        cfg = SimulatorConfig(width=160, height=120, duration_s=0.12, seed=3)
        source = SequenceSource.from_simulated(simulate(cfg), name="s")
        with run_lock({str(store.root)!r}, what="labelling run"):
            print("held", flush=True)
            sys.stdin.readline()
            label_source(source, LabelStore({str(store.root)!r}))
        """
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(RunLockedError, match=f"another labelling run \\(PID {proc.pid}"):
            with run_lock(store.root, what="labelling run"):  # no waiting: refused at once
                pass
        threading.Timer(1.0, lambda: (proc.stdin.write("go\n"), proc.stdin.flush())).start()
        t0 = time.monotonic()
        assert label_source(_source(0.12), store) == {}  # waited, then found complete labels
        assert time.monotonic() - t0 > 0.9
        assert store.read_manifest()["complete"] and _files(store)[1]
    finally:
        proc.communicate("")
    assert proc.returncode == 0
