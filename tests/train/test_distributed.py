"""DDP on the CPU (gloo, 2 processes): both ranks end with identical weights and buffers."""

from __future__ import annotations

import os
import socket

import pytest
import torch
import torch.multiprocessing as mp

from neurofeat.training.dataset import DatasetConfig, PairDataset
from neurofeat.training.distributed import init_distributed
from neurofeat.training.trainer import TrainConfig, train


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, world: int, port: int, dataset: PairDataset, out: str) -> None:
    os.environ.update(
        RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port),
    )  # fmt: skip
    torch.set_num_threads(1)
    ctx = init_distributed("gloo")
    try:
        cfg = TrainConfig(out_dir=out, model="superevent", epochs=1, batch_size=1,
                          max_steps_per_epoch=2, progress=False, seed=4)  # fmt: skip
        result = train(cfg, dataset, ctx)
        torch.save(result.model.state_dict(), os.path.join(out, f"rank{rank}.pt"))
    finally:
        torch.distributed.destroy_process_group()


def test_two_gloo_processes_end_with_identical_weights(tiny_labelled, tmp_path):
    source, store = tiny_labelled
    dataset = PairDataset([source], [store], DatasetConfig(crop=(40, 80), seed=3))
    mp.spawn(_worker, args=(2, _free_port(), dataset, str(tmp_path)), nprocs=2, join=True)
    s0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    s1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert s0.keys() == s1.keys()
    assert all(torch.equal(s0[k], s1[k]) for k in s0)
    from neurofeat.models import build_model

    init = build_model("superevent", seed=4).state_dict()
    key = "detector.hidden.conv.weight"
    assert not torch.equal(init[key], s0[key])  # the ranks trained, and in lockstep
    assert (tmp_path / "last.pt").is_file() and (tmp_path / "log.csv").is_file()


def test_environment_is_read_and_bad_values_are_refused(monkeypatch):
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(name, raising=False)
    assert not init_distributed().distributed
    monkeypatch.setenv("WORLD_SIZE", "two")
    with pytest.raises(ValueError, match="WORLD_SIZE='two'"):
        init_distributed()
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(ValueError, match="RANK=2 must be below WORLD_SIZE=2"):
        init_distributed()
    monkeypatch.setenv("RANK", "1")
    monkeypatch.delenv("MASTER_ADDR", raising=False)
    with pytest.raises(ValueError, match="MASTER_ADDR"):
        init_distributed()


def test_held_out_pairs_are_not_trained_on_and_log_their_loss(tiny_labelled, tmp_path):
    import json

    from neurofeat.training.step import validation_loss

    source, store = tiny_labelled
    dataset = PairDataset([source], [store], DatasetConfig(crop=(40, 80), seed=3))
    assert len(dataset) >= 3
    cfg = TrainConfig(out_dir=tmp_path, model="superevent", epochs=2, batch_size=1,
                      max_steps_per_epoch=2, progress=False, seed=4, val_pairs=1)  # fmt: skip
    result = train(cfg, dataset)
    epochs = json.loads((tmp_path / "log.json").read_text())["epochs"]
    assert len(epochs) == 2 and all("val_total" in e and "val_det" in e for e in epochs)
    # the logged value is the loss of the last pair, in eval mode, after that epoch
    from torch.utils.data import Subset

    from neurofeat.training.recipe import resolve_config

    loss = resolve_config(cfg, (40, 80), False)[0].loss_config()
    again = validation_loss(result.model.train(), Subset(dataset, [len(dataset) - 1]), 1, loss,
                            ("total",))  # fmt: skip
    assert again["val_total"] == pytest.approx(epochs[-1]["val_total"], rel=1e-5)
    with pytest.raises(ValueError, match="leaves no pair to train on"):
        train(TrainConfig(out_dir=tmp_path / "b", model="superevent", epochs=1, progress=False,
                          val_pairs=len(dataset)), dataset)  # fmt: skip
