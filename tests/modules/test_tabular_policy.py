import pytest
import torch
from tensordict import TensorDict

from memrl_trl.exact import TabularGrid
from memrl_trl.modules import make_tabular_policy, stack_params
from tests.helpers import TINY, compose_cfg


def _actor(init_std=1.0, seed=0):
    return make_tabular_policy(obs_scale=5, init_std=init_std, seed=seed)


def test_logits_are_the_table_row_of_each_cell():
    actor = _actor()
    table = actor.module[0].module.logits.detach()
    grid = TabularGrid(size=5)
    # TabularGrid's state order (x-major) is the table's row order: π at every cell is softmax(table)
    torch.testing.assert_close(grid.policy_probs(actor), torch.softmax(table, -1))
    cell = torch.tensor([[3.0, -2.0]])
    row = (3 + 5) * 11 + (-2 + 5)
    torch.testing.assert_close(actor.module[0].module(cell), table[row:row + 1])


def test_task_stacked_tables_answer_each_task_from_its_own_slice():
    actor = _actor()
    theta = stack_params(TensorDict.from_module(actor), 3).apply(lambda p: p + torch.randn_like(p))
    obs = torch.randint(-5, 6, (3, 7, 2)).float()                # [B, D, 2]
    net = actor.module[0].module
    with theta.to_module(actor):
        stacked = net(obs)
    for i in range(3):
        with theta[i].to_module(actor):
            torch.testing.assert_close(stacked[i], net(obs[i]))
    assert not torch.allclose(stacked[0], stacked[1])


def test_uniform_by_default_and_seeded():
    assert torch.all(_actor(init_std=0.0).module[0].module.logits == 0)
    torch.testing.assert_close(_actor(seed=3).module[0].module.logits, _actor(seed=3).module[0].module.logits)


def test_errors_say_how_to_fix_the_input():
    with pytest.raises(ValueError, match="integer grid half-width"):
        make_tabular_policy(obs_scale=2.5)
    with pytest.raises(ValueError, match="init_std must be >= 0"):
        make_tabular_policy(init_std=-1.0)
    with pytest.raises(ValueError, match="cells of the 11x11 grid"):
        _actor().module[0].module(torch.tensor([[6.0, 0.0]]))


@pytest.mark.slow
def test_policy_tabular_trains_sampled_and_exact(tmp_path):
    from memrl_trl.trainer import train

    for exact in ("false", "true"):
        tiny = [o for o in TINY if not o.startswith("policy.")]
        summary = train(compose_cfg([*tiny, "policy=tabular", f"exact={exact}", "inner.beta=1.0"]), tmp_path / exact)
        assert summary["iterations"] == 3
        assert 0.0 <= summary["normalized_adapted_return_mean"] <= 1.0
