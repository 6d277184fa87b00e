"""The spike-driven conversion (``sites="all"``): a neuron in front of every linear operator."""

import pytest
import torch
import torch.nn.functional as F
from torch import nn

import energy
import neurons
from neurofeat.models import build_model, convert_to_snn, load_model
from neurofeat.models.checkpoint import load_checkpoint, save_checkpoint
from neurofeat.models.introspection import spiking_sites
from neurofeat.models.maxvit import PartitionSelfAttention
from neurofeat.models.sites import SpikeSite, spike_sites

from .inputs import mcts_like


@pytest.fixture(scope="module")
def ann():
    return build_model("ann", seed=0)


@pytest.fixture(scope="module")
def snn_all(ann):
    return convert_to_snn(ann, [mcts_like(seed=s) for s in (10, 11, 12)], sites="all")


def _linear_rows(report):
    layers = report.layers
    return layers[layers["category"] == "linear"]


def test_all_puts_a_neuron_at_every_spike_site_with_the_right_sign(ann, snn_all):
    sites = dict(spike_sites(ann))
    assert len(sites) == 52  # 3 stage inputs + 7 per attention block x 6 + FPN 3 + heads 4
    modules = dict(snn_all.named_modules())
    for name, site in sites.items():
        node = modules[name]
        assert type(node) is (neurons.SignedMSFNode if site.signed else neurons.MSFNode), name
        assert node.D == 32 and node.bound is not None and node.bound > 0
    assert spike_sites(snn_all) == []
    unsigned = sorted(n for n, s in sites.items() if not s.signed)
    blocks = [f"backbone.stages.{i}.{b}_attn" for i in range(3) for b in ("window", "grid")]
    attention = [f"{b}.attn.attn_site" for b in blocks]
    assert unsigned == sorted(["backbone.stages.0.input_site", "semantic_site", *attention])
    table = spiking_sites(snn_all)
    assert (table["conversion"] == "all").sum() == 52 and (
        table["conversion"] == "paper"
    ).sum() == 45
    assert snn_all.spiking_sites == "all"


def test_paper_leaves_the_spike_sites_identities(ann):
    snn = convert_to_snn(ann, [mcts_like(seed=10)])
    assert len(spike_sites(snn)) == 52
    assert len([m for m in snn.modules() if isinstance(m, neurons.MultiLevelNode)]) == 45
    with pytest.raises(ValueError, match="sites must be one of paper, all, got 'some'"):
        convert_to_snn(ann, None, sites="some")


def test_the_stem_site_quantises_the_mcts_to_D_levels(ann):
    snn = convert_to_snn(ann, [mcts_like(seed=10)], sites="all", D=4)
    x = mcts_like(seed=3)
    with torch.no_grad():
        snn(x)
    stem = snn.backbone.stages[0].input_site
    # x_max is the calibration maximum, just below 1 for values in [0, 1).
    assert 0.99 < stem.x_max < 1.0 and stem.D == 4
    expected = torch.clamp(torch.floor(x / stem.step + 0.5), 0, 4)
    assert torch.equal(stem.last_counts, expected)


def test_explicit_attention_equals_sdpa():
    # The default explicit kernel, the path the neurons sit inside, and SDPA agree.
    torch.manual_seed(0)
    attn = PartitionSelfAttention(32, 8).eval()
    x = torch.randn(6, 25, 32)
    with torch.no_grad():
        explicit = attn(x)
        attn.kernel = "sdpa"  # this instance only
        fused = attn(x)
        assert PartitionSelfAttention.kernel == "explicit"
        attn.q_site = nn.Identity()  # any non-SpikeSite module selects the neurons' path
        sites = attn(x)
        attn.kernel = "SDPA"
        attn.q_site = SpikeSite()
        with pytest.raises(ValueError, match="kernel must be 'explicit' or 'sdpa', got 'SDPA'"):
            attn(x)
    torch.testing.assert_close(explicit, fused, rtol=1e-5, atol=1e-6)
    assert torch.equal(sites, explicit)  # the same ops in the same order


def test_the_counter_bills_every_linear_operator_as_synaptic_operations(ann, snn_all):
    # No special case in the counter: the sites are neurons, so their outputs are spike tensors.
    x = mcts_like(seed=4)
    snn_paper = convert_to_snn(ann, [mcts_like(seed=s) for s in (10, 11, 12)])
    paper = _linear_rows(energy.profile(snn_paper, x))
    spiking = _linear_rows(energy.profile(snn_all, x))
    assert paper["macs"].sum() > 0.2e9  # the dense operators of the module-specific conversion
    assert spiking["macs"].sum() == 0
    # (A layer whose input neurons all stayed silent bills 0 synops: some FPN convs of these
    # random weights.) The operators that read dense values under "paper" now bill synops:
    assert set(spiking.loc[spiking["synops"] > 0, "name"]) >= {
        "backbone.stages.0.downsample",
        "backbone.stages.2.grid_attn.attn.qkv",
        "backbone.stages.2.grid_attn.mlp.0",
        "backbone.stages.2.grid_attn.attn.proj",
        "fpn.reduce3.conv",
        "semantic_fusion.fuse",
        "semantic_fusion.se_reduce",
        "detector.classifier.conv",
    }


def test_all_sites_snn_tracks_the_ann_at_D_32(ann, snn_all):
    x = mcts_like(seed=4)  # not a calibration batch
    with torch.no_grad():
        a, s = ann(x), snn_all(x)
    cos = F.cosine_similarity(a.desc, s.desc, dim=1).mean().item()
    # Measured: 0.984 (seed 0 weights, three calibration inputs); the paper conversion: 0.998.
    assert cos > 0.97


def test_all_sites_checkpoint_round_trip_and_mismatch(snn_all, tmp_path):
    path = tmp_path / "snn_all.pt"
    save_checkpoint(path, snn_all, model_name="snn")
    loaded = load_checkpoint(path)
    assert loaded.model.spiking_sites == "all" and len(spike_sites(loaded.model)) == 0
    x = mcts_like(seed=5)
    with torch.no_grad():
        assert torch.equal(snn_all(x).desc, loaded.model(x).desc)
    assert load_model("snn", path, sites="all").calibration == "bounds from the checkpoint"
    with pytest.raises(ValueError, match="converted with sites='all', not 'paper'.*--spiking all"):
        load_model("snn", path)


def test_a_spike_site_is_a_free_identity_in_the_ann():
    site = SpikeSite(signed=False)
    x = torch.randn(3, 4)
    assert site(x) is x and list(site.parameters()) == [] and "signed=False" in repr(site)
