import pytest
import torch

# One thread: the tests use small tensors, where thread start-up costs more than it saves, and
# CI has only 2 cores (oversubscribing them made small-op tests up to 20x slower here).
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
