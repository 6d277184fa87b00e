"""The trainer: exact resumption, logs, the loss it minimises, SNN fine-tuning and conversion."""

from __future__ import annotations

import json

import pytest
import torch

from neurofeat.models import build_model
from neurofeat.models.checkpoint import load_checkpoint
from neurofeat.training.dataset import collate_pairs
from neurofeat.training.trainer import TrainConfig, compute_loss, train

TINY = dict(model="ann", batch_size=1, max_steps_per_epoch=1, progress=False, seed=2)


@pytest.fixture(scope="module")
def straight_run(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("straight")
    return train(TrainConfig(out_dir=str(out), epochs=2, **TINY), tiny_dataset), out


def test_two_epochs_equal_one_epoch_then_resume(straight_run, tiny_dataset, tmp_path):
    straight, _ = straight_run
    first = train(TrainConfig(out_dir=str(tmp_path), epochs=1, **TINY), tiny_dataset)
    assert first.epochs_done == 1
    resumed = train(TrainConfig(out_dir=str(tmp_path), epochs=2, resume=True, **TINY), tiny_dataset)
    assert resumed.epochs_done == 2
    a, b = straight.model.state_dict(), resumed.model.state_dict()
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    ea = load_checkpoint(straight.checkpoint, build_model("ann")).extra
    eb = load_checkpoint(resumed.checkpoint, build_model("ann")).extra
    sa, sb = ea["optimizer"]["state"], eb["optimizer"]["state"]
    assert all(torch.equal(sa[i][k], sb[i][k]) for i in sa for k in sa[i])
    assert [r["total"] for r in ea["history"]["steps"]] == [
        r["total"] for r in eb["history"]["steps"]
    ]


def test_training_writes_checkpoint_logs_and_plot(straight_run):
    result, out = straight_run
    lines = (out / "log.csv").read_text().strip().splitlines()
    assert lines[0] == "epoch,step,total,det,desc,sem,spikes,distill,event_free,lr"
    assert len(lines) == 3
    doc = json.loads((out / "log.json").read_text())
    assert [e["epoch"] for e in doc["epochs"]] == [0, 1] and doc["config"]["lr"] == 1e-3
    assert (out / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    extra = load_checkpoint(result.checkpoint, build_model("ann")).extra
    assert extra["epoch"] == 1 and extra["global_step"] == 2
    assert set(extra["rng"]) == {"torch", "numpy", "python"}
    assert not list(out.glob(".*.tmp"))  # no leftovers of the atomic writes


def test_compute_loss_is_det_plus_ten_desc_plus_sem(tiny_dataset):
    model = build_model("ann", seed=0)
    losses = compute_loss(model, collate_pairs([tiny_dataset[0]]))
    assert (
        min(float(losses.desc.detach()), float(losses.sem.detach()), float(losses.det.detach())) > 0
    )
    expected = losses.det + 10 * losses.desc + losses.sem
    assert torch.allclose(losses.total, expected)


def test_resume_refuses_other_settings_and_missing_checkpoints(
    straight_run, tiny_dataset, tmp_path
):
    _, out = straight_run
    with pytest.raises(ValueError, match="lr"):
        train(
            TrainConfig(out_dir=str(out), epochs=3, resume=True, **{**TINY, "lr": 5e-4}),
            tiny_dataset,
        )
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train(TrainConfig(out_dir=str(tmp_path), epochs=1, resume=True, **TINY), tiny_dataset)


def test_resume_refuses_another_dataset(straight_run, tiny_dataset, tiny_labelled):
    # #16 item 3: the same settings on other data (here: the same sequence under another
    # name, and fewer pairs) must not continue the run silently.
    from neurofeat.training.dataset import DatasetConfig, PairDataset, SequenceSource
    from neurofeat.training.runlock import dataset_identity

    _, out = straight_run
    source, store = tiny_labelled
    stored = load_checkpoint(out / "last.pt", build_model("ann")).extra["dataset"]
    assert stored == dataset_identity(tiny_dataset) and stored["pairs"] == len(tiny_dataset)
    renamed = SequenceSource(**{**source.__dict__, "name": "other"})
    other = PairDataset([renamed], [store], DatasetConfig(crop=(80, 120), seed=1))
    with pytest.raises(ValueError, match=r"dataset differs \(sequences: checkpoint \['tiny'\]"):
        train(TrainConfig(out_dir=str(out), epochs=3, resume=True, **TINY), other)
    fewer = PairDataset([source], [store], DatasetConfig(crop=(80, 120), seed=1))
    fewer.items = fewer.items[:-1]
    with pytest.raises(ValueError, match="digest: checkpoint .*; pairs: checkpoint"):
        train(TrainConfig(out_dir=str(out), epochs=3, resume=True, **TINY), fewer)


def test_snn_fine_tuning_moves_weights_through_surrogate_gradients(
    straight_run, tiny_dataset, tmp_path
):
    ann, _ = straight_run
    converted = train(
        TrainConfig(out_dir=str(tmp_path / "conv"), epochs=0, init_checkpoint=str(ann.checkpoint),
                    calibration_samples=2, **{**TINY, "model": "snn"}),
        tiny_dataset,
    )  # fmt: skip
    tuned = train(
        TrainConfig(out_dir=str(tmp_path / "ft"), epochs=1,
                    init_checkpoint=str(converted.checkpoint), **{**TINY, "model": "snn"}),
        tiny_dataset,
    )  # fmt: skip
    before, after = converted.model.state_dict(), tuned.model.state_dict()
    changed = [
        k for k in before if before[k].is_floating_point() and not torch.equal(before[k], after[k])
    ]
    # The first convolution sits below every spiking neuron: it only moves if gradients pass them.
    assert "backbone.stages.0.downsample.weight" in changed
    assert len(changed) > 0.9 * len([k for k in before if k.endswith("weight")])
    loaded = load_checkpoint(tuned.checkpoint)
    assert loaded.model_name == "snn" and len(loaded.neuron_bounds) == 45
    assert all(v > 0 for v in loaded.neuron_bounds.values())


def test_bad_train_settings_name_the_field():
    with pytest.raises(ValueError, match="TrainConfig.model"):
        TrainConfig(out_dir="x", model="resnet")
    with pytest.raises(ValueError, match="TrainConfig.batch_size"):
        TrainConfig(out_dir="x", batch_size=0)
    with pytest.raises(ValueError, match="epochs=0"):
        TrainConfig(out_dir="x", epochs=0)


def test_spike_penalty_adds_lambda_times_the_mean_count_per_neuron(tiny_dataset):
    from neurofeat.models import convert_to_snn
    from neurofeat.training.trainer import SpikeCounts

    batch = collate_pairs([tiny_dataset[0]])
    x = torch.cat([batch["mcts_a"], batch["mcts_b"]])
    snn = convert_to_snn(build_model("ann", seed=0), [x], sites="all", D=4)
    snn.train()
    plain = compute_loss(snn, batch)
    penalised = compute_loss(snn, batch, spike_penalty=0.5)
    torch.testing.assert_close(penalised.spikes, plain.spikes)
    torch.testing.assert_close(penalised.total, plain.total + 0.5 * plain.spikes)
    # spikes = (1/S) sum_s mean|n_s|, by hand from the neurons' own counts
    from spikingjelly.activation_based import functional as sj_functional

    sj_functional.reset_net(snn)
    with torch.no_grad(), SpikeCounts(snn) as counts:
        snn(x)
    nodes = [m for m in snn.modules() if hasattr(m, "last_counts") and m.last_counts is not None]
    assert len(counts.values) == len(nodes) == 97
    by_hand = sum(float(m.last_counts.abs().mean()) for m in nodes) / len(nodes)
    assert float(counts.mean()) == pytest.approx(by_hand, rel=1e-5)
    assert 0 < by_hand < 4
    # the penalty's gradient reaches the first convolution through the surrogates
    snn.zero_grad()
    sj_functional.reset_net(snn)
    compute_loss(snn, batch, spike_penalty=1.0).spikes.backward()
    grad = snn.backbone.stages[0].downsample.weight.grad
    assert grad is not None and float(grad.abs().sum()) > 0


def test_spike_penalty_and_sites_settings_are_checked():
    with pytest.raises(ValueError, match="spike_penalty applies to SNN fine-tuning"):
        TrainConfig(out_dir="x", spike_penalty=0.1)
    with pytest.raises(ValueError, match="TrainConfig.spike_penalty must be a finite number"):
        TrainConfig(out_dir="x", model="snn", spike_penalty=-1.0)
    with pytest.raises(ValueError, match="TrainConfig.sites"):
        TrainConfig(out_dir="x", model="snn", sites="most")
    with pytest.raises(ValueError, match="desc_similarity must be one of cosine, superevent"):
        TrainConfig(out_dir="x", desc_similarity="l2")
