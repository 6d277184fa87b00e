"""Where the spike penalty counts (all, active or inactive positions of the activity gate) and
the loss on keypoint probability at event-free pixels (issue 29)."""

from __future__ import annotations

import pytest
import torch

from neurofeat.models import build_model, convert_to_snn
from neurofeat.models.gating import ActivityGate, activity_mask
from neurofeat.training.dataset import collate_pairs
from neurofeat.training.step import SpikeCounts, event_free_loss, reset_states, spatial_layout
from neurofeat.training.trainer import TrainConfig, compute_loss


def _half_silent_input(tiny_dataset) -> tuple[dict, torch.Tensor]:
    """A batch whose views have no event in their left half, and the two views stacked."""
    batch = dict(collate_pairs([tiny_dataset[0]]))
    for key in ("mcts_a", "mcts_b"):
        batch[key] = batch[key].clone()
        batch[key][..., :60] = 0
    return batch, torch.cat([batch["mcts_a"], batch["mcts_b"]])


@pytest.fixture(scope="module")
def snn_and_batch(tiny_dataset):
    batch, x = _half_silent_input(tiny_dataset)
    snn = convert_to_snn(build_model("ann", seed=0), [x], sites="all", D=4)
    return snn, batch, x


def _nodes(snn):
    from neurons import MultiLevelNode

    return [m for m in snn.modules() if isinstance(m, MultiLevelNode)]


def test_a_map_is_told_from_the_token_layouts_inside_attention():
    assert spatial_layout(torch.Size([2, 32, 40, 60]), (80, 120), 2) == (False, 40, 60)
    assert spatial_layout(torch.Size([2, 40, 60, 32]), (80, 120), 2) == (True, 40, 60)
    assert spatial_layout(torch.Size([2, 10, 80, 120]), (80, 120), 2) == (False, 80, 120)
    assert spatial_layout(torch.Size([96, 4, 25, 8]), (80, 120), 2) is None  # groups x heads
    assert spatial_layout(torch.Size([96, 25, 32]), (80, 120), 2) is None  # groups x tokens
    assert spatial_layout(torch.Size([2, 64]), (80, 120), 2) is None  # pooled


@pytest.mark.parametrize("at", ["active", "inactive"])
def test_the_count_at_gated_positions_is_the_per_sample_mean_there_by_hand(snn_and_batch, at):
    snn, _, x = snn_and_batch
    gate = ActivityGate(activity_mask(x))
    order = []  # the neurons in the order they fire (not the order of their modules)
    reset_states(snn)
    with torch.no_grad(), SpikeCounts(snn, gate, at, x) as counts:
        handles = [m.register_forward_hook(lambda m, a, o: order.append(m)) for m in _nodes(snn)]
        snn(x)
    for h in handles:
        h.remove()
    nodes = _nodes(snn)
    assert len(order) == len(nodes)
    by_hand = []
    for node in order:
        n = node.last_counts.abs().float()
        layout = spatial_layout(n.shape, (80, 120), 2)
        if layout is None:
            if at == "active":  # token layouts keep the plain mean
                by_hand.append(float(n.mean()))
            continue
        last, h, w = layout
        keep = gate.keep(h, w)[:, 0]  # [B, h, w]
        where = keep if at == "active" else ~keep
        per_sample = []  # samples without such positions are left out of the mean
        for s in range(n.shape[0]):
            values = n[s].permute(2, 0, 1) if last else n[s]  # [C, h, w]
            chosen = values[:, where[s]]
            if chosen.numel():
                per_sample.append(float(chosen.mean()))
        by_hand.append(sum(per_sample) / len(per_sample) if per_sample else 0.0)
    assert len(counts.values) == len(by_hand)
    assert len(by_hand) < len(nodes) if at == "inactive" else len(by_hand) == len(nodes)
    torch.testing.assert_close(
        torch.stack(counts.values), torch.tensor(by_hand), rtol=1e-5, atol=1e-6
    )
    # the ungated network fires where nothing happened (biases and norm offsets): the reason
    # for the loss
    assert float(counts.mean()) > 0.1


def test_the_inactive_count_pulls_on_the_weights_and_differs_from_the_plain_one(snn_and_batch):
    snn, batch, _ = snn_and_batch
    snn.train()
    snn.zero_grad()
    plain = compute_loss(snn, batch, spike_penalty=1.0)
    reset_states(snn)
    inactive = compute_loss(snn, batch, spike_penalty=1.0, spike_penalty_at="inactive")
    assert abs(float(inactive.spikes.detach()) - float(plain.spikes.detach())) > 1e-3
    inactive.spikes.backward()
    grad = snn.backbone.stages[0].downsample.weight.grad
    assert grad is not None and float(grad.abs().sum()) > 0
    snn.eval()


def test_event_free_loss_is_the_keypoint_mass_on_pixels_without_an_event_nearby():
    logits = torch.full((1, 65, 2, 2), -1e4)
    logits[0, 64] = 0.0  # every cell: "no keypoint" ...
    logits[0, 64, 0, 0] = -1e4
    logits[0, 1 * 8 + 1, 0, 0] = 0.0  # ... but cell (0, 0): all mass on pixel (1, 1)
    logits[0, 64, 0, 1] = -1e4
    logits[0, 2 * 8 + 5, 0, 1] = 0.0  # cell (0, 1): all mass on pixel (2, 13)
    x = torch.zeros(1, 10, 16, 16)
    x[0, 4, 3, 3] = 0.5  # one event at (3, 3): its 5x5 patch covers (1, 1), not (2, 13)
    assert float(event_free_loss(logits, x)) == pytest.approx(1 / 4)  # one cell's mass, of 4
    soft = torch.randn(1, 65, 2, 2, requires_grad=True)
    event_free_loss(soft, x).backward()  # it moves the mass off event-free pixels
    assert float(soft.grad[0, 2 * 8 + 5, 0, 1]) > 0 and float(soft.grad[0, 64, 0, 1]) < 0
    x[0, 4, 2, 13] = 0.5  # an event by the second keypoint too
    assert float(event_free_loss(logits, x)) == pytest.approx(0.0, abs=1e-6)


def test_event_free_loss_is_added_with_its_weight(snn_and_batch):
    snn, batch, _ = snn_and_batch
    plain = compute_loss(snn, batch)
    reset_states(snn)
    weighed = compute_loss(snn, batch, event_free_weight=3.0)
    assert float(weighed.event_free.detach()) > 0  # the left half has no event
    torch.testing.assert_close(weighed.total, plain.total + 3.0 * weighed.event_free)


def test_the_new_settings_are_checked():
    with pytest.raises(ValueError, match="spike_penalty_at must be one of all, active"):
        TrainConfig(out_dir="x", model="snn", spike_penalty_at="closed")
    with pytest.raises(ValueError, match="event_free_weight must be a finite number >= 0"):
        TrainConfig(out_dir="x", model="snn", event_free_weight=-1.0)
    with pytest.raises(ValueError, match="event_free_weight applies to SNN fine-tuning"):
        TrainConfig(out_dir="x", model="ann", event_free_weight=1.0)
    snn = build_model("ann", seed=0)
    with pytest.raises(ValueError, match="need the gate and the input"):
        SpikeCounts(snn, at="inactive")
    with pytest.raises(ValueError, match="spike positions must be one of"):
        SpikeCounts(snn, at="everywhere")


def test_the_new_recipe_fields_resolve_against_old_checkpoints_and_the_gate():
    from neurofeat.training.recipe import DEFAULTS, Recipe, resolve_recipe

    old = Recipe(**{**DEFAULTS.set_fields(), "spike_penalty_at": None, "event_free_weight": None,
                    "gate_threshold": None, "gated": True})  # fmt: skip
    # resuming a run written before the fields existed: its objective had their defaults
    with pytest.raises(ValueError, match="--spike-penalty-at: checkpoint all, now inactive"):
        resolve_recipe(Recipe(spike_penalty_at="inactive"), old, source="last.pt", resume=True,
                       snn=True)  # fmt: skip
    with pytest.raises(ValueError, match="--gate-threshold: checkpoint 0.2, now 0.5"):
        resolve_recipe(Recipe(gate_threshold=0.5), old, source="last.pt", resume=True, snn=True)
    resumed = resolve_recipe(Recipe(), old, source="last.pt", resume=True, snn=True).recipe
    assert (resumed.spike_penalty_at, resumed.event_free_weight, resumed.gate_threshold) == (
        "all", 0.0, 0.2)  # fmt: skip
    # a threshold for a network that is not gated is refused, not recorded and ignored
    with pytest.raises(ValueError, match="--gate-threshold 0.3 applies to a gated network"):
        resolve_recipe(Recipe(gate_threshold=0.3), None, source=None, snn=True)
    assert resolve_recipe(Recipe(gate_threshold=0.3, gated=True), None, source=None,
                          snn=True).recipe.gate_threshold == 0.3  # fmt: skip
    with pytest.raises(ValueError, match="spike_penalty_at applies to SNN fine-tuning"):
        TrainConfig(out_dir="x", model="ann", spike_penalty_at="inactive")
