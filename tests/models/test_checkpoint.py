"""Checkpoints: round trip, atomic write, safe load, and errors that name what is wrong."""

import os

import pytest
import torch

from neurofeat.models import SuperEvent, build_model
from neurofeat.models.checkpoint import (
    CheckpointError,
    CheckpointMismatchError,
    load_checkpoint,
    save_checkpoint,
)

from .inputs import mcts_like


@pytest.fixture(scope="module")
def ann_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "ann.pt"
    model = build_model("ann", seed=5)
    with torch.no_grad():  # make BN statistics non-default so the round trip is tested on them
        model.detector.hidden.bn.running_mean.uniform_(-1, 1)
    save_checkpoint(path, model, model_name="ann", extra={"epoch": 3, "auc": [0.2, 0.4]})
    return path, model


def test_checkpoint_round_trip_rebuilds_the_same_network(ann_file):
    path, model = ann_file
    loaded = load_checkpoint(path)
    assert loaded.model_name == "ann" and loaded.extra == {"epoch": 3, "auc": [0.2, 0.4]}
    assert not loaded.model.training
    x = mcts_like(h=40, w=80)
    with torch.no_grad():
        a, b = model(x), loaded.model(x)
    for key in a.keys():
        assert torch.equal(a[key], b[key]), key


def test_checkpoint_loads_into_a_given_model(ann_file):
    path, model = ann_file
    target = build_model("ann", seed=99)
    assert load_checkpoint(path, target).model is target
    for (k, v), w in zip(model.state_dict().items(), target.state_dict().values(), strict=True):
        assert torch.equal(v, w), k


def test_save_is_atomic_and_replaces_existing_file(tmp_path):
    path = tmp_path / "m.pt"
    path.write_bytes(b"old")
    save_checkpoint(path, build_model("superevent"), model_name="superevent")
    assert os.listdir(tmp_path) == ["m.pt"]  # no temporary file left behind
    assert load_checkpoint(path).model_name == "superevent"


def test_save_refuses_missing_directory_and_unpicklable_extra(tmp_path):
    model = build_model("superevent")
    with pytest.raises(ValueError, match="does not exist"):
        save_checkpoint(tmp_path / "nope" / "m.pt", model, model_name="superevent")
    with pytest.raises(TypeError, match=r"extra\['fn'\] is a builtin_function"):
        save_checkpoint(tmp_path / "m.pt", model, model_name="superevent", extra={"fn": print})
    assert os.listdir(tmp_path) == []


def test_loading_into_another_architecture_names_the_differing_keys(ann_file):
    path, _ = ann_file
    with pytest.raises(CheckpointMismatchError) as err:
        load_checkpoint(path, build_model("superevent"))
    msg = str(err.value)
    assert "'ann'" in msg and "'superevent'" in msg
    assert "unexpected keys: semantic_attention.alpha" in msg


def test_mis_shaped_and_missing_keys_are_named(tmp_path):
    path = tmp_path / "small.pt"
    save_checkpoint(path, SuperEvent(descriptor_dim=128), model_name="superevent")
    with pytest.raises(CheckpointMismatchError, match=r"descriptor\.out\.conv\.weight "):
        load_checkpoint(path, build_model("superevent"))
    with pytest.raises(CheckpointMismatchError, match=r"\(checkpoint \(128, 256, 1, 1\), model"):
        load_checkpoint(path, build_model("superevent"))
    save_checkpoint(path, build_model("superevent"), model_name="superevent")
    with pytest.raises(CheckpointMismatchError, match="missing keys: semantic_attention.alpha"):
        load_checkpoint(path, build_model("ann"))


def test_corrupt_truncated_and_foreign_files_raise_checkpoint_error(ann_file, tmp_path):
    path, _ = ann_file
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="truncated.pt.*corrupt, truncated"):
        load_checkpoint(truncated)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(CheckpointError, match="garbage.pt"):
        load_checkpoint(garbage)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(2)}, foreign)
    with pytest.raises(CheckpointError, match="not a neurofeat checkpoint"):
        load_checkpoint(foreign)
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_checkpoint(tmp_path / "missing.pt")


class _Payload:
    """A class that torch.load(weights_only=True) must refuse to unpickle."""


def test_pickled_code_is_refused_by_weights_only_load(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"format": "neurofeat.checkpoint", "obj": _Payload()}, path)
    with pytest.raises(CheckpointError, match="evil.pt"):
        load_checkpoint(path)


def test_a_checkpoint_from_before_the_architecture_field_loads_as_the_compact_head(tmp_path):
    # The first version's files (the weights shipped before issue 14) have no 'architecture'.
    compact = build_model("ann", semantic="compact", seed=4)
    path = tmp_path / "old.pt"
    save_checkpoint(path, compact, model_name="ann")
    payload = torch.load(path, weights_only=True)
    del payload["architecture"]
    torch.save(payload, path)
    loaded = load_checkpoint(path).model
    assert loaded.semantic == "compact"
    for (k, v), w in zip(compact.state_dict().items(), loaded.state_dict().values(), strict=True):
        assert torch.equal(v, w), k
    save_checkpoint(path, build_model("ann", seed=4), model_name="ann")
    assert load_checkpoint(path).model.semantic == "paper"


@pytest.fixture
def full_disk(tmp_path):
    """A real 12 MB tmpfs (needs permission to mount; skipped, saying so, where there is none)."""
    import subprocess

    mount = tmp_path / "tiny"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=12M", "tmpfs", str(mount)],
                          capture_output=True)  # fmt: skip
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({done.stderr.decode().strip()[:80]})")
    yield mount
    subprocess.run(["umount", str(mount)], check=False)


def test_a_full_disk_while_saving_is_an_oserror_and_the_old_checkpoint_stays(full_disk):
    # issue 16, item 7: torch.save's RuntimeError ("unexpected pos ...") was a traceback
    path = full_disk / "last.pt"
    save_checkpoint(path, build_model("superevent", seed=1), model_name="superevent")  # 6.0 MB
    before = path.read_bytes()
    with pytest.raises(OSError, match="No space left on device") as info:
        save_checkpoint(path, build_model("ann"), model_name="ann")  # 9.7 MB: 15.7 MB at once
    assert info.value.filename == str(path)
    assert path.read_bytes() == before and sorted(p.name for p in full_disk.iterdir()) == [
        "last.pt"
    ]
