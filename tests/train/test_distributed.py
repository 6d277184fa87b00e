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
