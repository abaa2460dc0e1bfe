import pytest
import torch

PAPER_GOALS = [[4, 4], [-4, 3], [2, -4]]


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture
def paper_goals():
    return torch.tensor(PAPER_GOALS, dtype=torch.float32)


@pytest.fixture(autouse=True)
def _root_logger_as_it_was():
    """Give the root logger back its handlers and level after each test: an in-process ``cli.main`` lets Hydra
    configure logging with handlers on the test's captured streams, which a later forked child would write to
    after pytest closed them ('--- Logging error ---' in its output)."""
    import logging

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    for handler in list(root.handlers):
        if handler not in handlers:
            root.removeHandler(handler)
    root.setLevel(level)
