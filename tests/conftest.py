import pytest
import torch

PAPER_GOALS = [[4, 4], [-4, 3], [2, -4]]


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture
def paper_goals():
    return torch.tensor(PAPER_GOALS, dtype=torch.float32)
