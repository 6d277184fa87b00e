r"""MaxViT backbone of SuperEvent / E-S2Feat: window and grid attention, no MBConv.

Structure (REFERENCE §2, checked against the public SuperEvent code): three stages with 32/64/128
channels at strides 2/4/8. Each stage is

1. a 3×3 stride-2 convolution without bias, followed by a channels-last LayerNorm (eps 1e-5);
2. one (window-attention, grid-attention) pair. Each attention block is pre-norm:

   .. math::

       x \leftarrow x + \mathrm{LS}_1(\mathrm{Attn}(\mathrm{LN}_1(x))), \qquad
       x \leftarrow x + \mathrm{LS}_2(\mathrm{MLP}(\mathrm{LN}_2(x)))

   with LayerScale :math:`\mathrm{LS}(x) = \gamma \odot x` (γ initialised to 5e-5), LN eps 5e-5,
   and :math:`\mathrm{MLP} = \mathrm{Linear}(d, 4d) \to \mathrm{GELU} \to \mathrm{Linear}(4d, d)`.
   The first LN of the window block is an identity (the stage's downsampling LN already normalised).

Attention is plain multi-head softmax attention inside 5×5 token groups, head dimension 8, scale
:math:`d_h^{-1/2}`, no relative-position bias and no positional embedding. The *window* partition
groups 5×5 neighbouring tokens; the *grid* partition groups 5×5 tokens spaced ``H/5`` (``W/5``)
apart, i.e. a dilated, image-wide sparse pattern.

Every GELU is its own ``nn.GELU`` module (one per block, six in the backbone) so that
``neurons.convert`` can replace each site by a spiking GELU. The inputs of the other linear
operators pass through :class:`~neurofeat.models.sites.SpikeSite` identities (each stage's
input, each block's ``qkv`` / ``fc1`` / ``proj`` inputs, q, k, v and the attention weights),
which the spike-driven conversion (``sites="all"``) makes neurons. The attention is the explicit
``softmax(q kᵀ / √d_h) v`` (two batched matmuls around a softmax; the neurons of ``"all"`` sit
inside it), or ``F.scaled_dot_product_attention`` with
``PartitionSelfAttention.kernel = "sdpa"`` and on other devices than the CPU.

Tensors: the backbone takes and returns channels-first ``[B, C, H, W]``; the attention blocks work
channels-last ``[B, H, W, C]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from neurons.ops import compiling_inference

from .gating import current_gate, select
from .sites import SpikeSite

__all__ = [
    "MaxViTConfig",
    "LayerScale",
    "PartitionSelfAttention",
    "PartitionAttentionBlock",
    "MaxViTStage",
    "MaxViTBackbone",
    "window_partition",
    "window_reverse",
    "grid_partition",
    "grid_reverse",
]


@dataclass(frozen=True)
class MaxViTConfig:
    """Configuration of the MaxViT backbone (defaults are SuperEvent's).

    Attributes:
        in_channels: input channels (10 for MCTS).
        stage_channels: channels of each stage (32, 64, 128).
        partition_size: side of the window / grid token group (5).
        dim_head: channels per attention head (8).
        mlp_ratio: hidden width of the MLP relative to the stage width (4).
        layer_scale_init: initial LayerScale γ (5e-5).
        block_norm_eps: LayerNorm eps inside the attention blocks (5e-5).
        downsample_norm_eps: LayerNorm eps after each stage's stride-2 convolution (1e-5).
    """

    in_channels: int = 10
    stage_channels: tuple[int, ...] = (32, 64, 128)
    partition_size: int = 5
    dim_head: int = 8
    mlp_ratio: int = 4
    layer_scale_init: float = 5e-5
    block_norm_eps: float = 5e-5
    downsample_norm_eps: float = 1e-5

    def __post_init__(self) -> None:
        if self.in_channels < 1:
            raise ValueError(f"in_channels must be >= 1, got {self.in_channels}")
        if len(self.stage_channels) < 1:
            raise ValueError("stage_channels must name at least one stage")
        for c in self.stage_channels:
            if c < 1 or c % self.dim_head != 0:
                raise ValueError(
                    f"stage_channels entries must be positive multiples of dim_head="
                    f"{self.dim_head}, got {self.stage_channels}"
                )
        if self.partition_size < 1:
            raise ValueError(f"partition_size must be >= 1, got {self.partition_size}")
        if self.mlp_ratio < 1:
            raise ValueError(f"mlp_ratio must be >= 1, got {self.mlp_ratio}")

    @property
    def stride(self) -> int:
        """Total downsampling factor of the backbone (2 per stage)."""
        return 2 ** len(self.stage_channels)


# --------------------------------------------------------------------------- partitions (pure)


def window_partition(x: torch.Tensor, p: int) -> torch.Tensor:
    """Split ``x`` [B, H, W, C] into non-overlapping p×p windows -> [B·(H/p)·(W/p), p·p, C]."""
    b, h, w, c = x.shape
    x = x.view(b, h // p, p, w // p, p, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, p * p, c)


def window_reverse(windows: torch.Tensor, p: int, h: int, w: int) -> torch.Tensor:
    """Inverse of :func:`window_partition`: [B·(H/p)·(W/p), p·p, C] -> [B, H, W, C]."""
    c = windows.shape[-1]
    x = windows.view(-1, h // p, w // p, p, p, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, h, w, c)


def grid_partition(x: torch.Tensor, p: int) -> torch.Tensor:
    """Split ``x`` [B, H, W, C] into p×p token groups spaced (H/p, W/p) apart.

    Group ``(i, j)`` holds the tokens at rows ``i + k·H/p`` and columns ``j + l·W/p`` for
    ``k, l = 0..p-1``. Output ``[B·(H/p)·(W/p), p·p, C]``.
    """
    b, h, w, c = x.shape
    x = x.view(b, p, h // p, p, w // p, c).permute(0, 2, 4, 1, 3, 5)
    return x.reshape(-1, p * p, c)


def grid_reverse(groups: torch.Tensor, p: int, h: int, w: int) -> torch.Tensor:
    """Inverse of :func:`grid_partition`: [B·(H/p)·(W/p), p·p, C] -> [B, H, W, C]."""
    c = groups.shape[-1]
    x = groups.view(-1, h // p, w // p, p, p, c).permute(0, 3, 1, 4, 2, 5)
    return x.reshape(-1, h, w, c)


# --------------------------------------------------------------------------------- modules


class LayerScale(nn.Module):
    r"""Per-channel scale :math:`\gamma \odot x` on the last axis, γ initialised to ``init``."""

    def __init__(self, dim: int, init: float) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), float(init)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma

    def extra_repr(self) -> str:
        return f"dim={self.gamma.numel()}"


@torch.library.custom_op("neurofeat::partition_attention", mutates_args=())
def _partition_attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, scale: float
) -> torch.Tensor:
    """``softmax(q kᵀ · scale) v`` as two batched matmuls around a softmax: ``[N, h, L, d]``.

    The compiled networks' attention: the eager model's own code (:func:`_attention`) as one
    opaque operator, so that inductor neither fuses the softmax its own way (other sums) nor
    lets its pattern matcher turn it back into the flash kernel."""
    return _attention(q, k, v, scale)


def _attention(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    scale: float,
    weights_site: nn.Module | None = None,
    v_site: nn.Module | None = None,
    key_bias: torch.Tensor | None = None,
    query_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """``softmax(q kᵀ · scale + key_bias) v``; the spike sites of ``sites="all"``, if given, see
    the attention weights and then ``v`` before the two meet. ``key_bias`` ``[N, 1, 1, L]``
    (-1e4 at gated-out keys, :mod:`neurofeat.models.gating`) gives those keys a weight of 0, and
    ``query_mask`` ``[N, 1, L, 1]`` (bool, False: gated out) zeroes the weights of those
    queries."""
    logits = (q @ k.transpose(-2, -1)).mul_(scale)
    if key_bias is not None:
        logits = logits + key_bias
    weights = torch.softmax(logits, dim=-1)
    if query_mask is not None:  # gated-out queries attend to nothing (no spike, no product)
        weights = select(weights, query_mask)
    if weights_site is not None:
        weights = weights_site(weights)
    if v_site is not None:
        v = v_site(v)
    return weights @ v


@_partition_attention.register_fake
def _partition_attention_fake(q, k, v, scale):
    return q.new_empty((*q.shape[:-1], v.shape[-1]))


class PartitionSelfAttention(nn.Module):
    r"""Multi-head self-attention over token groups, channels-last.

    .. math::

        \mathrm{Attn}(X) = \mathrm{softmax}\!\left(\frac{Q K^\top}{\sqrt{d_h}}\right) V\,W_o + b_o

    ``qkv`` is one ``Linear(d, 3d)``; its output is laid out head-major, ``[heads, (q, k, v), d_h]``
    along the channel axis, as in the public SuperEvent weights.

    Input and output ``[N, L, C]`` (N token groups of L tokens).

    ``kernel`` (a class attribute; set it on an instance to change one model): ``"explicit"``
    (default) computes the attention as two batched matmuls around a softmax, on the CPU
    1.2-1.7x faster than the flash kernel of ``F.scaled_dot_product_attention`` on these
    25-token groups of head size 8 (``benchmarks/attention.py``); compiled networks call the
    same code as the opaque ``neurofeat::partition_attention`` in inference, so they keep the
    eager values.
    ``"sdpa"`` runs ``F.scaled_dot_product_attention``, as every device but the CPU does.
    """

    kernel = "explicit"

    def __init__(self, dim: int, dim_head: int = 8) -> None:
        super().__init__()
        if dim % dim_head != 0:
            raise ValueError(f"dim={dim} must be a multiple of dim_head={dim_head}")
        self.dim = dim
        self.dim_head = dim_head
        self.num_heads = dim // dim_head
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.q_site = SpikeSite(signed=True)
        self.k_site = SpikeSite(signed=True)
        self.v_site = SpikeSite(signed=True)
        self.attn_site = SpikeSite(signed=False)  # softmax weights, in [0, 1]
        self.proj_site = SpikeSite(signed=True)

    def _sites_spiking(self) -> bool:
        return not all(
            type(m) is SpikeSite for m in (self.q_site, self.k_site, self.v_site, self.attn_site)
        )

    def forward(self, x: torch.Tensor, token_mask: torch.Tensor | None = None) -> torch.Tensor:
        n, length, c = x.shape
        if token_mask is not None:  # gated: inactive tokens neither attend nor are attended to
            return self._gated(x, token_mask)
        qkv = self.qkv(x).view(n, length, self.num_heads, 3 * self.dim_head).transpose(1, 2)
        q, k, v = qkv.chunk(3, dim=-1)  # each [N, heads, L, d_h]
        scale = self.dim_head**-0.5
        if self._sites_spiking():
            q, k = self.q_site(q), self.k_site(k)
            out = _attention(q, k, v, scale, self.attn_site, self.v_site)
        elif self.kernel not in ("explicit", "sdpa"):
            raise ValueError(f"kernel must be 'explicit' or 'sdpa', got {self.kernel!r}")
        elif self.kernel == "sdpa" or not q.is_cpu:
            out = F.scaled_dot_product_attention(q, k, v)
        elif compiling_inference(qkv):
            # (A compiled training step traces the explicit ops below instead.)
            out = torch.ops.neurofeat.partition_attention(q, k, v, scale)
        else:
            out = _attention(q, k, v, scale)
        return self.proj(self.proj_site(out.transpose(1, 2).reshape(n, length, c)))

    def _gated(self, x: torch.Tensor, token_mask: torch.Tensor) -> torch.Tensor:
        """The explicit attention with ``token_mask`` ``[N, L, 1]`` (bool, False: inactive): q,
        k, v and the output of inactive tokens zeroed (after the qkv bias), inactive keys
        weighted 0."""
        n, length, c = x.shape
        qkv = select(self.qkv(x), token_mask).view(n, length, self.num_heads, 3 * self.dim_head)
        q, k, v = qkv.transpose(1, 2).chunk(3, dim=-1)
        key_bias = torch.where(token_mask.reshape(n, 1, 1, length), 0.0, -1e4).to(x.dtype)
        rows = token_mask.reshape(n, 1, length, 1)
        if self._sites_spiking():
            q, k = self.q_site(q), self.k_site(k)
            out = _attention(q, k, v, self.dim_head**-0.5, self.attn_site, self.v_site, key_bias,
                             rows)  # fmt: skip
        else:
            out = _attention(q, k, v, self.dim_head**-0.5, key_bias=key_bias, query_mask=rows)
        out = select(out.transpose(1, 2).reshape(n, length, c), token_mask)
        return select(self.proj(self.proj_site(out)), token_mask)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, heads={self.num_heads}, dim_head={self.dim_head}"


class PartitionAttentionBlock(nn.Module):
    """Pre-norm window or grid attention block with MLP, channels-last ``[B, H, W, C]``.

    H and W must be multiples of ``partition_size``.
    """

    def __init__(
        self,
        dim: int,
        partition: str,
        config: MaxViTConfig,
        skip_first_norm: bool = False,
    ) -> None:
        super().__init__()
        if partition not in ("window", "grid"):
            raise ValueError(f"partition must be 'window' or 'grid', got {partition!r}")
        self.dim = dim
        self.partition = partition
        self.partition_size = config.partition_size
        eps = config.block_norm_eps
        self.norm1 = nn.Identity() if skip_first_norm else nn.LayerNorm(dim, eps=eps)
        self.attn_in = SpikeSite(signed=True)  # the qkv input (a LayerNorm output)
        self.attn = PartitionSelfAttention(dim, config.dim_head)
        self.ls1 = LayerScale(dim, config.layer_scale_init)
        self.norm2 = nn.LayerNorm(dim, eps=eps)
        self.mlp_in = SpikeSite(signed=True)  # the fc1 input (a LayerNorm output)
        hidden = dim * config.mlp_ratio
        # One nn.GELU instance per block: each is its own spiking-GELU site after conversion.
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))
        self.ls2 = LayerScale(dim, config.layer_scale_init)

    def _attend(self, x: torch.Tensor) -> torch.Tensor:
        _, h, w, _ = x.shape
        p = self.partition_size
        if self.partition == "window":
            return window_reverse(self.attn(window_partition(x, p)), p, h, w)
        return grid_reverse(self.attn(grid_partition(x, p)), p, h, w)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gate = current_gate()
        if gate is not None:
            return self._gated(x, gate.channels_last(x.shape[1], x.shape[2]))
        x = x + self.ls1(self._attend(self.attn_in(self.norm1(x))))
        return x + self.ls2(self.mlp(self.mlp_in(self.norm2(x))))

    def _gated(self, x: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        """The block with inactive positions (``m`` ``[B, H, W, 1]`` bool, False) zeroed after
        every norm and bias, and masked out of the attention (:mod:`neurofeat.models.gating`)."""
        _, h, w, _ = x.shape
        p = self.partition_size
        part, rev = (window_partition, window_reverse) if self.partition == "window" else (
            grid_partition, grid_reverse)  # fmt: skip
        tokens = self.attn_in(select(self.norm1(x), m))
        attended = rev(self.attn(part(tokens, p), token_mask=part(m, p)), p, h, w)
        x = select(x + self.ls1(attended), m)
        hidden = select(self.mlp[0](self.mlp_in(select(self.norm2(x), m))), m)
        return select(x + self.ls2(select(self.mlp[2](self.mlp[1](hidden)), m)), m)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, partition={self.partition!r}, size={self.partition_size}"


class MaxViTStage(nn.Module):
    """Stride-2 3×3 conv (no bias) + LayerNorm, then one window and one grid attention block.

    Input ``[B, C_in, H, W]``, output ``[B, C_out, H/2, W/2]``.
    """

    def __init__(
        self, in_channels: int, out_channels: int, config: MaxViTConfig, first: bool = False
    ) -> None:
        super().__init__()
        # The downsampling conv's input: the MCTS (in [0, 1]) for the first stage, the previous
        # stage's residual sum otherwise.
        self.input_site = SpikeSite(signed=not first)
        self.downsample = nn.Conv2d(
            in_channels, out_channels, kernel_size=3, stride=2, padding=1, bias=False
        )
        self.norm = nn.LayerNorm(out_channels, eps=config.downsample_norm_eps)
        self.window_attn = PartitionAttentionBlock(
            out_channels, "window", config, skip_first_norm=True
        )
        self.grid_attn = PartitionAttentionBlock(out_channels, "grid", config)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.norm(self.downsample(self.input_site(x)).permute(0, 2, 3, 1))  # -> [B, H, W, C]
        gate = current_gate()
        if gate is not None:
            x = select(x, gate.channels_last(x.shape[1], x.shape[2]))
        x = self.grid_attn(self.window_attn(x))
        return x.permute(0, 3, 1, 2)  # -> [B, C, H, W]


class MaxViTBackbone(nn.Module):
    """Three MaxViT stages; returns the feature map of every stage.

    Input ``[B, in_channels, H, W]`` with H, W multiples of ``stride · partition_size`` (40 for the
    defaults: the last stage at 1/8 must split into 5×5 groups). Output: a list of
    ``[B, C_s, H/2^s, W/2^s]`` for s = 1..3.
    """

    def __init__(self, config: MaxViTConfig | None = None) -> None:
        super().__init__()
        self.config = config or MaxViTConfig()
        stages = []
        c_in = self.config.in_channels
        for i, c_out in enumerate(self.config.stage_channels):
            stages.append(MaxViTStage(c_in, c_out, self.config, first=i == 0))
            c_in = c_out
        self.stages = nn.ModuleList(stages)

    @property
    def out_channels(self) -> tuple[int, ...]:
        """Channels of each returned feature map."""
        return self.config.stage_channels

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        features = []
        # Every convolution reads channels-last (the later stages' inputs are permuted views of
        # channels-last tensors): compiled and eager sums then agree (neurofeat.models.inference).
        x = x.contiguous(memory_format=torch.channels_last)
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features

    def extra_repr(self) -> str:
        c = self.config
        return (
            f"in_channels={c.in_channels}, stage_channels={c.stage_channels}, "
            f"partition_size={c.partition_size}, dim_head={c.dim_head}"
        )
