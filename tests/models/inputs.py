"""The MCTS-like input the model tests share: sparse random surfaces, seeded."""

import torch


def mcts_like(b: int = 1, h: int = 80, w: int = 120, seed: int = 0) -> torch.Tensor:
    """``[b, 10, h, w]``: about 10 % of the values in ``[0, 1)``, the rest 0, as an MCTS."""
    g = torch.Generator().manual_seed(seed)
    hit = torch.rand(b, 10, h, w, generator=g) < 0.1
    return torch.rand(b, 10, h, w, generator=g) * hit
