"""experiments/compare_draws.py: two draws of a results page, compared seed set against seed set."""

import json
import math
import statistics
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

import compare_draws  # noqa: E402


def test_difference_interval_is_welch_with_the_conservative_degrees_of_freedom():
    old, new = [1.0, 2.0, 4.0], [3.0, 5.0, 6.0, 9.0]
    diff, low, high = compare_draws.difference_ci(old, new)
    se = math.sqrt(statistics.variance(old) / 3 + statistics.variance(new) / 4)
    assert diff == pytest.approx(statistics.fmean(new) - statistics.fmean(old))
    # min(3, 4) - 1 = 2 degrees of freedom: t = 4.303
    assert (low, high) == pytest.approx((diff - 4.303 * se, diff + 4.303 * se))


def _presets_page(per_seed: list[list[float]]) -> dict:
    return {"commit": "abc", "rows": {"memrl (own adaptation)": {
        "steps": [0, 1], "sampled_undiscounted_return_per_seed": per_seed,
        "sampled_undiscounted_return_per_seed_per_goal": [[[0.0]]]}}}


def test_a_shift_beyond_the_spread_disagrees_and_a_reshuffle_agrees(tmp_path):
    old = _presets_page([[-50.0, -30.0], [-52.0, -33.0], [-51.0, -31.0]])
    same = _presets_page([[-51.0, -31.0], [-50.0, -33.0], [-52.0, -30.0]])
    shifted = _presets_page([[-50.5, -20.0], [-51.5, -21.0], [-51.0, -22.0]])
    assert not any(r["disagrees"] for r in compare_draws.compare(old, same))
    rows = compare_draws.compare(old, shifted)
    assert [(r["column"], r["disagrees"]) for r in rows] == [("k=0", False), ("k=1", True)]
    # the per-goal values are not a per-seed quantity
    assert {r["quantity"] for r in rows} == {"sampled_undiscounted_return_per_seed"}

    (tmp_path / "old.json").write_text(json.dumps(old))
    (tmp_path / "new.json").write_text(json.dumps(shifted))
    data = compare_draws.main([str(tmp_path / "old.json"), str(tmp_path / "new.json"), "--out", str(tmp_path / "o")])
    assert data["disagreeing"] == 1
    assert "**disagrees**" in (tmp_path / "o" / "new_draws.md").read_text()


def test_a_grown_goal_set_is_compared_on_the_shared_goals_from_the_per_goal_values():
    def page(goals, per_goal):   # per_goal[seed][goal][k]
        per_seed = [[sum(g[j] for g in seed) / len(seed) for j in range(2)] for seed in per_goal]
        return {"goals": goals, "rows": {"memrl": {"steps": [0, 1], "sampled_return_per_seed": per_seed,
                                                   "sampled_return_per_seed_per_goal": per_goal}}}
    old = page([[1.0], [2.0]], [[[-10, -5], [-20, -9]], [[-11, -6], [-21, -8]], [[-10, -4], [-19, -10]]])
    # two more goals, far worse: on all goals the new draw looks worse, on the shared two it is the same
    new = page([[1.0], [2.0], [3.0], [4.0]],
               [[[-10, -5], [-20, -9], [-90, -90], [-95, -95]], [[-11, -6], [-21, -8], [-91, -90], [-94, -96]],
                [[-10, -4], [-19, -10], [-90, -91], [-96, -95]]])
    assert compare_draws.shared_goals(old, new) == ([0, 1], [0, 1])
    rows = compare_draws.compare(old, new)
    assert [r["quantity"] for r in rows] == ["sampled_return_per_seed"] * 2
    assert all(r["difference"] == pytest.approx(0.0) and not r["disagrees"] for r in rows)
    with pytest.raises(SystemExit, match="disjoint"):
        compare_draws.compare(old, page([[5.0]], [[[-1, -1]]] * 3))


def test_seeds_tables_compare_per_task_and_unrelated_files_are_refused():
    old = {"table": {"adapted t=300": {"per_seed_per_task": [[0.9, 0.95], [0.92, 0.97]]}}}
    new = {"table": {"adapted t=300": {"per_seed_per_task": [[0.91, 0.96], [0.93, 0.94]]}}}
    rows = compare_draws.compare(old, new)
    assert [r["column"] for r in rows] == ["task 0", "task 1", "mean over tasks"]
    assert rows[2]["old_mean"] == pytest.approx((0.9 + 0.95 + 0.92 + 0.97) / 4)
    with pytest.raises(SystemExit, match="share no"):
        compare_draws.compare(old, {"table": {"other": {"per_seed_per_task": [[1.0]]}}})


@pytest.mark.skipif(not (Path(__file__).resolve().parents[1] / ".git").exists(), reason="not a git checkout")
def test_a_published_draw_is_read_from_git():
    data, spec = compare_draws.load("HEAD:experiments/results/plain_step_seeds.json")
    assert spec.startswith("HEAD:") and data["seeds"] == list(range(10))
    with pytest.raises(SystemExit, match="cannot read"):
        compare_draws.load("HEAD:no/such/file.json")


def test_sweep_rows_are_compared_per_configuration_and_task():
    def sweep(per_seed_per_task):
        return {"rows": [{"config": ["inner.steps=16", "policy.hidden=64"], "seeds": [0, 1],
                          "per_seed_per_task": per_seed_per_task}]}
    rows = compare_draws.compare(sweep([[0.5, 0.9], [0.6, 0.8]]), sweep([[0.5, 0.9], [0.6, 0.8]]))
    assert {r["row"] for r in rows} == {"inner.steps=16 policy.hidden=64"}
    assert [r["column"] for r in rows] == ["task 0", "task 1", "mean over tasks"]
    assert all(r["identical"] and not r["disagrees"] for r in rows)
    moved = compare_draws.compare(sweep([[0.5, 0.9], [0.6, 0.8]]), sweep([[0.5, 0.9], [0.6, 0.81]]))
    assert [r["identical"] for r in moved] == [True, False, False]


def test_generalisation_curves_are_compared_at_the_chosen_inner_steps():
    def page(shift):
        per_seed = [[0.1 + shift, 0.5 + shift, 0.8], [0.12 + shift, 0.52 + shift, 0.82], [0.11 + shift, 0.49, 0.8]]
        return {"curves": {"meta-learned w (MEMRL)": {"steps": [0, 1, 2], "per_seed": per_seed,
                                                      "normalized_return_mean": [0.0, 0.0, 0.0]}}}
    rows = compare_draws.compare(page(0.0), page(0.3), columns=["k=0", "k=2"])
    assert [(r["column"], r["disagrees"]) for r in rows] == [("k=0", True), ("k=2", False)]
    assert {r["quantity"] for r in rows} == {"per_seed"}
    with pytest.raises(SystemExit, match="columns are labelled like k=0"):
        compare_draws.compare(page(0.0), page(0.3), columns=["task 0"])


def test_theorem1_runs_are_grouped_by_series_and_horizon_with_seeds_as_the_draws():
    def runs(last):
        return {"runs": [{"eta": 10.0, "nu": 0.0, "T": 100, "seed": s, "mean_grad_sq": g, "V_final": 2.0 + s,
                          "grad_sq_final": 0.01} for s, g in enumerate([0.034, 0.033, last])]
                + [{"eta": 10.0, "nu": 0.0, "T": 30000, "seed": 0, "mean_grad_sq": 0.005, "V_final": 3.0,
                    "grad_sq_final": 0.001}]}
    rows = compare_draws.compare(runs(0.032), runs(0.032))
    assert {r["row"] for r in rows} == {"η=10 ν=0 T=100", "η=10 ν=0 T=30000"}
    assert all(r["identical"] for r in rows)
    changed = {(r["row"], r["column"]): r for r in compare_draws.compare(runs(0.032), runs(0.0321))}
    assert not changed[("η=10 ν=0 T=100", "mean_grad_sq")]["identical"]
    assert changed[("η=10 ν=0 T=100", "V_final")]["identical"]
    # one seed: no interval, so it cannot disagree
    assert changed[("η=10 ν=0 T=30000", "mean_grad_sq")]["old_n"] == 1


def test_the_largest_relative_difference_is_taken_seed_for_seed():
    assert compare_draws._relative([2.0, -4.0], [2.2, -4.0]) == pytest.approx(0.1)
    assert compare_draws._relative([2.0, 0.0], [2.0, 1.0]) is None       # no relative difference to a zero
    assert compare_draws._relative([2.0], [2.0, 3.0]) is None            # other seeds
