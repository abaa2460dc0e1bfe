"""Task samplers: the draws, the train / held-out splits, and validation against an env's task spec."""

import pytest
import torch
from tensordict import TensorDict

from memrl_trl.envs import (
    BoxTaskSampler,
    DiscreteTaskSampler,
    FixedTaskSampler,
    GridNavigationEnv,
    PointNavigationEnv,
    UniformTaskSampler,
    validate_tasks,
)
from memrl_trl.envs.family import env_facts, flat_task_fields, task_index


def _rows(td, key="goal"):
    return {tuple(x) for x in td[key].tolist()}


def test_fixed_sampler_draws_distinct_paper_goals(paper_goals):
    s = FixedTaskSampler(goal=paper_goals.tolist())
    g = torch.Generator().manual_seed(0)
    seen = set()
    for _ in range(30):
        batch = s.sample(2, g)
        assert batch.batch_size == torch.Size([2]) and len(_rows(batch)) == 2
        seen |= _rows(batch)
    assert seen == {tuple(x) for x in paper_goals.tolist()}
    assert _rows(s.eval_tasks()) == seen                           # no held_out: evaluate on the training goals
    with pytest.raises(ValueError, match=r"meta_batch_size to a value in \[1, 3\]"):
        s.sample(4, g)
    held = FixedTaskSampler(goal=[[0, 0], [1, 1]], held_out={"goal": [[2, 2]]})
    assert _rows(held.eval_tasks()) == {(2.0, 2.0)} and _rows(held.train_tasks) == {(0.0, 0.0), (1.0, 1.0)}


def test_fixed_sampler_rejects_ragged_or_empty_lists():
    with pytest.raises(ValueError, match="one value per task"):
        FixedTaskSampler(goal=[[0, 0], [1, 1]], speed=[1.0])
    with pytest.raises(ValueError, match="at least one task field"):
        FixedTaskSampler()
    with pytest.raises(ValueError, match="held_out has fields"):
        FixedTaskSampler(goal=[[0, 0]], held_out={"speed": [1.0]})


def test_uniform_sampler_split_is_disjoint_complete_and_reproducible():
    a = UniformTaskSampler(held_out_fraction=0.2, split_seed=7)
    b = UniformTaskSampler(held_out_fraction=0.2, split_seed=7)
    assert torch.equal(a.held_out_goals, b.held_out_goals)
    train, held = _rows(a.train_tasks), _rows(a.eval_tasks())
    assert not train & held and len(train | held) == 121 and len(held) == round(0.2 * 121)
    other = UniformTaskSampler(held_out_fraction=0.2, split_seed=8)
    assert not torch.equal(other.held_out_goals, a.held_out_goals)
    assert _rows(a.sample(10, torch.Generator().manual_seed(0))) <= train


def test_discrete_sampler_is_the_product_of_the_values_with_a_split():
    s = DiscreteTaskSampler(direction=[-1.0, 1.0])
    assert s.train_tasks["direction"].tolist() == [-1.0, 1.0]
    assert s.eval_tasks()["direction"].tolist() == [-1.0, 1.0]    # nothing to hold out from two directions
    both = DiscreteTaskSampler(direction=[-1.0, 1.0], speed=[0.5, 1.0, 2.0], held_out_fraction=0.34, split_seed=1)
    combos = {(d, v) for d, v in zip(both.train_tasks["direction"].tolist(), both.train_tasks["speed"].tolist())}
    held = {(d, v) for d, v in zip(both.eval_tasks()["direction"].tolist(), both.eval_tasks()["speed"].tolist())}
    assert len(combos) == 4 and len(held) == 2 and not combos & held
    assert combos | held == {(d, v) for d in (-1.0, 1.0) for v in (0.5, 1.0, 2.0)}
    with pytest.raises(ValueError, match="lists a value twice"):
        DiscreteTaskSampler(direction=[1.0, 1.0])
    with pytest.raises(ValueError, match=r"held_out_fraction must be in \[0, 1\)"):
        DiscreteTaskSampler(direction=[-1.0, 1.0], held_out_fraction=1.0)
    with pytest.raises(ValueError, match="leave at least one task on each side"):
        DiscreteTaskSampler(direction=[-1.0, 1.0], held_out_fraction=0.1)


def test_box_sampler_draws_inside_the_box_and_holds_out_a_fixed_set():
    s = BoxTaskSampler(goal={"low": [-0.5, -0.2], "high": [0.5, 0.2]}, num_eval_tasks=5, split_seed=3)
    g = torch.Generator().manual_seed(0)
    draws = torch.cat([s.sample(20, g)["goal"] for _ in range(50)])
    assert draws.shape == (1000, 2)
    assert (draws[:, 0].abs() <= 0.5).all() and (draws[:, 1].abs() <= 0.2).all()
    assert draws[:, 0].min() < -0.45 and draws[:, 0].max() > 0.45             # it fills the box
    assert abs(float(draws[:, 1].mean())) < 0.02
    assert torch.equal(s.eval_tasks()["goal"], BoxTaskSampler(goal={"low": [-0.5, -0.2], "high": [0.5, 0.2]},
                                                              num_eval_tasks=5, split_seed=3).eval_tasks()["goal"])
    assert s.train_tasks is None and s.max_meta_batch_size is None
    pool = BoxTaskSampler(goal={"low": [0.0, 0.0], "high": [1.0, 1.0]}, num_eval_tasks=3, num_train_tasks=4)
    assert len(pool.train_tasks) == 4 and not _rows(pool.train_tasks) & _rows(pool.eval_tasks())
    assert _rows(pool.sample(4, g)) == _rows(pool.train_tasks)
    with pytest.raises(ValueError, match=r"tasks\.goal needs finite bounds with low <= high"):
        BoxTaskSampler(goal={"low": [1.0, 0.0], "high": [0.0, 1.0]})
    with pytest.raises(ValueError, match=r"tasks\.goal must be a box"):
        BoxTaskSampler(goal=[0.0, 1.0])


def test_validation_names_the_field_and_the_allowed_range(paper_goals):
    grid = GridNavigationEnv(num_tasks=2)
    FixedTaskSampler(goal=paper_goals.tolist()).check(grid)
    with pytest.raises(ValueError, match=r"tasks\.goal \[\[0\.0, 6\.0\]\] lie outside the grid.*\[-5, 5\]"):
        FixedTaskSampler(goal=[[0, 6]]).check(grid)
    with pytest.raises(ValueError, match=r"tasks\.goal must be integer grid cells"):
        FixedTaskSampler(goal=[[0.5, 1]]).check(grid)
    with pytest.raises(ValueError, match=r"fields \['speed'\] but GridNavigationEnv takes \['goal'\]"):
        FixedTaskSampler(speed=[1.0]).check(grid)
    with pytest.raises(ValueError, match=r"tasks\.goal must have shape \[num_tasks, 2\]"):
        validate_tasks(TensorDict(goal=torch.zeros(2, 3), batch_size=[2]), grid)
    # the whole box is checked against the spec's bounds, not only the draws
    with pytest.raises(ValueError, match=r"box's low and high.*goal.*lie outside the allowed range \[-5, 5\]"):
        BoxTaskSampler(goal={"low": [-6.0, 0.0], "high": [0.0, 0.0]}).check(_BoundedGoalEnv())
    point = PointNavigationEnv(num_tasks=2)
    BoxTaskSampler(goal={"low": [-0.5, -0.5], "high": [0.5, 0.5]}).check(point)
    with pytest.raises(ValueError, match=r"tasks\.goal must be finite"):
        FixedTaskSampler(goal=[[float("nan"), 0.0]]).check(point)


class _BoundedGoalEnv(GridNavigationEnv):
    """The grid's spec bounds without its integer-cell rule (to reach the spec check)."""

    def validate_tasks(self, tasks):
        pass


def test_env_facts_read_the_policy_sizes_off_the_specs():
    grid = env_facts(GridNavigationEnv(num_tasks=2, size=4))
    assert (grid["obs_dim"], grid["num_actions"], grid["obs_scale"]) == (2, 5, 4.0) and "action_dim" not in grid
    point = env_facts(PointNavigationEnv(num_tasks=2, max_action=0.2))
    assert (point["obs_dim"], point["action_dim"], point["obs_scale"]) == (2, 2, 1.0)
    assert point["action_low"] == pytest.approx([-0.2, -0.2]) and point["action_high"] == pytest.approx([0.2, 0.2])


def test_task_index_and_json_fields():
    pool = TensorDict(goal=torch.tensor([[0.0, 1.0], [2.0, 3.0]]), speed=torch.tensor([1.0, 2.0]), batch_size=[2])
    assert task_index(pool[1], pool) == 1 and task_index(pool[0], pool) == 0
    other = TensorDict(goal=torch.tensor([0.0, 1.0]), speed=torch.tensor(2.0), batch_size=[])
    assert task_index(other, pool) is None
    assert flat_task_fields(pool) == {"goal": [[0, 1], [2, 3]], "speed": [1, 2]}
    assert flat_task_fields(TensorDict(v=torch.tensor([0.25]), batch_size=[1])) == {"v": [0.25]}
