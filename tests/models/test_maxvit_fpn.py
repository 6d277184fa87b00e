"""MaxViT partitions and attention, and the PAFPN wiring, against hand-written references."""

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from neurofeat.models import PAFPN, MaxViTBackbone, MaxViTConfig, PartitionSelfAttention
from neurofeat.models.maxvit import grid_partition, grid_reverse, window_partition, window_reverse


def coords(h: int, w: int) -> torch.Tensor:
    """[1, H, W, 2] tensor whose channels are (row, col)."""
    r, c = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    return torch.stack([r, c], dim=-1)[None].float()


@settings(max_examples=20, deadline=None)
@given(st.integers(1, 3), st.integers(1, 3), st.integers(1, 4), st.integers(1, 2))
def test_partitions_are_inverted_by_their_reverse(nh, nw, p, b):
    h, w = nh * p, nw * p
    x = torch.randn(b, h, w, 3)
    assert torch.equal(window_reverse(window_partition(x, p), p, h, w), x)
    assert torch.equal(grid_reverse(grid_partition(x, p), p, h, w), x)


def test_window_partition_groups_neighbouring_tokens():
    groups = window_partition(coords(10, 15), 5)  # [2*3, 25, 2]
    assert groups.shape == (6, 25, 2)
    g = groups[4]  # window row 1, column 1
    assert set(g[:, 0].tolist()) == {5.0, 6.0, 7.0, 8.0, 9.0}
    assert set(g[:, 1].tolist()) == {5.0, 6.0, 7.0, 8.0, 9.0}


def test_grid_partition_groups_tokens_spaced_h_over_p_apart():
    groups = grid_partition(coords(10, 15), 5)  # spacing 2 rows, 3 columns
    g = groups[1 * 3 + 2]  # offset (row 1, col 2)
    assert set(g[:, 0].tolist()) == {1.0, 3.0, 5.0, 7.0, 9.0}
    assert set(g[:, 1].tolist()) == {2.0, 5.0, 8.0, 11.0, 14.0}


def test_attention_is_plain_scaled_softmax_with_head_major_qkv():
    attn = PartitionSelfAttention(16, dim_head=8)
    x = torch.randn(3, 25, 16)
    qkv = attn.qkv(x).view(3, 25, 2, 24)  # [N, L, heads, (q k v) · d_h]
    q, k, v = qkv[..., :8], qkv[..., 8:16], qkv[..., 16:]
    scores = torch.einsum("nlhd,nmhd->nhlm", q, k) * 8**-0.5
    ref = torch.einsum("nhlm,nmhd->nlhd", scores.softmax(-1), v).reshape(3, 25, 16)
    torch.testing.assert_close(attn(x), attn.proj(ref), atol=1e-5, rtol=1e-5)


def test_window_block_skips_first_norm_and_grid_block_keeps_it():
    stage = MaxViTBackbone().stages[0]
    assert isinstance(stage.window_attn.norm1, torch.nn.Identity)
    assert isinstance(stage.grid_attn.norm1, torch.nn.LayerNorm)
    assert stage.grid_attn.norm1.eps == 5e-5 and stage.norm.eps == 1e-5
    assert stage.downsample.bias is None and stage.downsample.stride == (2, 2)
    torch.testing.assert_close(stage.window_attn.ls1.gamma, torch.full((32,), 5e-5))


def test_backbone_features_have_stage_channels_and_strides():
    feats = MaxViTBackbone()(torch.rand(1, 10, 40, 80))
    assert [tuple(f.shape) for f in feats] == [(1, 32, 20, 40), (1, 64, 10, 20), (1, 128, 5, 10)]


def test_pafpn_wiring_output_and_site_count():
    fpn = PAFPN()
    feats = [torch.randn(1, 32, 20, 40), torch.randn(1, 64, 10, 20), torch.randn(1, 128, 5, 10)]
    assert fpn(feats).shape == (1, 128, 5, 10)
    assert sum(isinstance(m, torch.nn.SiLU) for m in fpn.modules()) == 32
    assert len(fpn.td2.m) == 2 and not fpn.td2.m[0].shortcut
    # the bottom-up path reuses the reduced top-down maps: changing C3 alters every output
    # position through reduce3, which feeds both the top-down and the last bottom-up concat
    out_a = fpn(feats)
    feats[2] = feats[2] + 1.0
    assert not torch.allclose(out_a, fpn(feats))


def test_maxvit_config_rejects_channels_not_divisible_by_head_dim():
    with pytest.raises(ValueError, match="dim_head=8"):
        MaxViTConfig(stage_channels=(30, 64, 128))
