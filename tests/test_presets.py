"""experiment=tuned and its sweep compose, build, and keep the paper's algorithm; the paper preset is unchanged;
the experiment scripts run end to end on tiny budgets."""

import json
import math
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir

from memrl_trl.meta import MEMRL
from memrl_trl.trainer import build
from tests.helpers import CONF, ROOT, TINY, compose_cfg


def run_script(tmp_path, *args, timeout=900) -> None:
    """Run an experiment script with its results and runs under tmp_path (the committed results stay as they are)."""
    env = {"MEMRL_RESULTS_DIR": str(tmp_path / "res"), "MEMRL_RUNS_DIR": str(tmp_path / "runs"), "PATH": ""}
    subprocess.run([sys.executable, *args], cwd=ROOT, check=True, capture_output=True, timeout=timeout, env=env)


def test_tuned_preset_composes_builds_and_keeps_the_papers_algorithm():
    cfg = compose_cfg(["experiment=tuned"])
    # the same algorithm: MEMRL with the paper's λ and B, step 8's aggregation (a meta-optimizer on λ(θ̃ - w))
    assert cfg.algo._target_ == "memrl_trl.meta.MEMRL"
    assert cfg.algo.lam == 2.0 and cfg.algo.meta_batch_size == 2 and cfg.iterations == 200
    assert list(cfg.tasks.goal) == [[4, 4], [-4, 3], [2, -4]]
    # the choices inside the paper's freedom
    assert cfg.inner.optimizer._target_ == "torch.optim.Adam"
    assert (cfg.inner.steps, cfg.inner.beta) == (24, 0.005)
    assert cfg.estimator.baseline == "leave_one_out" and cfg.estimator.entropy_coeff == 0.1
    assert cfg.algo.meta_optimizer._target_ == "torch.optim.Adam" and cfg.algo.alpha == 0.003
    assert cfg.env.num_trajectories == 40 and cfg.policy.hidden == 256 and cfg.env.start == "uniform"
    parts = build(cfg)
    try:
        algo = parts.algo
        assert isinstance(algo, MEMRL) and algo.loss.entropy_coeff == 0.1 and algo.meta_optimizer is not None
    finally:
        parts.close()


def test_paper_preset_has_no_entropy_bonus_and_the_literal_values():
    cfg = compose_cfg(["experiment=paper"])
    assert cfg.estimator.entropy_coeff == 0.0 and cfg.algo.meta_optimizer is None and cfg.estimator.baseline == "none"
    assert (cfg.inner.steps, cfg.inner.beta, cfg.inner.optimizer) == (8, 0.02, None)
    assert (cfg.algo.lam, cfg.algo.alpha, cfg.env.num_trajectories) == (2.0, 0.1, 10)


def test_tuned_sweep_is_a_hydra_sweep_over_the_tuned_preset():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["experiment=tuned_sweep"], return_hydra_config=True)
    params = cfg.hydra.sweeper.params
    assert set(params) == {"estimator.entropy_coeff", "policy.hidden", "inner.steps", "seed"}
    assert "0.1" in params["estimator.entropy_coeff"].split(",") and "256" in params["policy.hidden"].split(",")
    assert cfg.estimator.entropy_coeff == 0.1 and cfg.inner.beta == 0.005      # the rest is the tuned preset


@pytest.mark.slow
def test_sweep_runs_under_train_py_and_the_report_tabulates_it(tmp_path):
    sweep = tmp_path / "sweep"
    subprocess.run([sys.executable, "train.py", "-m", *TINY, "experiment=tuned_sweep", "iterations=1",
                    "estimator.entropy_coeff=0,0.1", "policy.hidden=8", "inner.steps=2", "seed=0",
                    f"hydra.sweep.dir={sweep}"], cwd=ROOT, check=True, capture_output=True, timeout=300)
    assert len(list(sweep.glob("*/summary.json"))) == 2
    run_script(tmp_path, "experiments/sweep_report.py", str(sweep), "--name", "s", timeout=120)
    rows = json.loads((tmp_path / "res" / "s.json").read_text())["rows"]
    assert sorted(c for r in rows for c in r["config"] if c.startswith("estimator.")) == [
        "estimator.entropy_coeff=0", "estimator.entropy_coeff=0.1"]


@pytest.mark.slow
def test_seeds_script_quick(tmp_path):
    # --name: a variant set by overrides gets its own page and cache, not the preset's
    run_script(tmp_path, "experiments/seeds.py", "--experiment", "paper", "--quick", "--name", "paper_small_seeds",
               "env.num_trajectories=3", "policy.hidden=8", timeout=600)
    assert not (tmp_path / "res" / "paper_seeds_quick.json").exists()
    data = json.loads((tmp_path / "res" / "paper_small_seeds_quick.json").read_text())
    assert data["seeds"] == [0, 1] and data["iterations"] == 10
    assert set(data["targets"]) >= {"adapted_mean_per_task_ge_0.9", "no_seed_below_0.8"}
    final = data["table"]["adapted t=10"]["per_seed_per_task"]
    assert data["adapted_lowest_task_per_seed"] == [min(v) for v in final]
    assert data["adapted_lowest_seed_per_task"] == [min(v[i] for v in final) for i in range(3)]
    assert data["seeds_with_a_task_below_0.9"] == sum(min(v) < 0.9 for v in final)
    assert (tmp_path / "res" / "paper_small_seeds_quick.png").exists()


@pytest.mark.slow
def test_generalisation_and_baselines_scripts_quick(tmp_path):
    run_script(tmp_path, "experiments/generalisation.py", "--quick", "--baselines", "fomaml")
    gen = json.loads((tmp_path / "res" / "generalisation_quick.json").read_text())
    assert set(gen["curves"]) == {"meta-learned w (MEMRL)", "random init", "multitask w", "fomaml w",
                                  "fomaml w, fomaml's own adaptation"}
    assert all(len(c["normalized_return_mean"]) == 3 * gen["K"] + 1 for c in gen["curves"].values())
    # equal sampled transitions: MEMRL draws K batches per iteration, FO-MAML K + 1
    T, K = gen["iterations_memrl"], gen["K"]
    assert gen["batches_per_iteration_baselines"] == {"fomaml": K + 1}
    assert gen["iterations_baselines"] == {"fomaml": round(T * K / (K + 1))}
    run_script(tmp_path, "experiments/baselines.py", "--quick", "--seeds", "0", "--algos", "memrl", "multitask")
    base = json.loads((tmp_path / "res" / "baselines_paper_quick.json").read_text())
    t = base["table"]
    # equal budgets: multitask draws 1 batch per iteration where MEMRL draws K = 8
    budget = {a: t[a]["sampled_transitions"] for a in ("memrl", "multitask")}
    assert len(set(budget.values())) == 1, budget
    assert t["multitask"]["iterations"] == 8 * t["memrl"]["iterations"]


@pytest.mark.slow
def test_theorem1_script_quick(tmp_path):
    run_script(tmp_path, "experiments/theorem1.py", "--quick", timeout=600)
    data = json.loads((tmp_path / "res" / "theorem1_quick.json").read_text())
    exact, inexact, literal = data["series"]
    assert (exact["eta"], exact["nu"], inexact["nu"], literal["eta"]) == (2.0, 0.0, 0.3, 1.0)
    assert [r["T"] for r in exact["rows"]] == [4, 8, 16]
    assert all(r["mean"] > 0 for ser in data["series"] for r in ser["rows"])
    assert 0 < data["max_curvature"] < data["lam"]
    assert (tmp_path / "res" / "theorem1_quick.png").exists()


@pytest.mark.slow
def test_point_nav_script_quick(tmp_path):
    out = tmp_path / "out"
    run_script(tmp_path, "experiments/point_nav.py", "--quick", "--out", str(out), timeout=300)
    data = json.loads((out / "point_nav_baselines_quick.json").read_text())
    K = compose_cfg(["experiment=point_nav", "algo=memrl"]).inner.steps
    assert data["seeds"] == [0] and data["algos"] == ["memrl", "fomaml"] and data["K"] == data["eval_steps"] == K
    assert set(data["rows"]) == {"memrl (own adaptation)", "fomaml (own adaptation)", "random init",
                                 "fomaml w, MEMRL's adaptation"}
    for row in data["rows"].values():
        assert row["steps"] == list(range(K + 1))
        for metric in ("sampled_undiscounted_return", "sampled_return"):
            mean, (lo, hi) = row[f"{metric}_mean"], row[f"{metric}_ci95"]
            assert len(mean) == len(lo) == len(hi) == K + 1
            assert all(a <= m <= b for a, m, b in zip(lo, mean, hi))
            assert all(m < 0 for m in mean)           # every reward is -‖s' - g‖ < 0
            assert len(row[f"{metric}_per_seed_per_goal"][0]) == data["num_goals"] == 3
        # undiscounted Σ r_h and discounted Σ γ^h r_h of negative rewards: |discounted| < |undiscounted|
        assert all(u < d for u, d in zip(row["sampled_undiscounted_return_mean"], row["sampled_return_mean"]))
    # equal sampled transitions: MEMRL draws K batches per iteration, FO-MAML K_fomaml + 1
    s, T = data["settings"], data["iterations_memrl"]
    assert s["memrl"]["batches_per_iteration"] == K and s["memrl"]["iterations"] == T
    assert s["fomaml"]["batches_per_iteration"] == s["fomaml"]["K"] + 1
    assert s["fomaml"]["iterations"] == round(T * K / (s["fomaml"]["K"] + 1))
    assert all(data["wall_time_s"][a] > 0 for a in ("memrl", "fomaml"))
    # one seed has no CI: the "clearly above" targets stay undecided instead of claiming a result
    targets = {t["key"]: t["met"] for t in data["targets"]}
    assert targets["b_memrl_clearly_above_its_k0"] is None and targets["b_memrl_clearly_above_random_init"] is None
    assert isinstance(targets["a_memrl_ge_best_baseline"], bool)
    md = (out / "point_nav_baselines_quick.md").read_text()
    assert "| method | k=0 (before adaptation) |" in md and f"k={K} = K" in md and "--quick" in md
    assert (out / "point_nav_baselines_quick.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (ROOT / "docs" / "results" / "point_nav_baselines_quick.json").exists()


@pytest.mark.slow
def test_cheetah_vel_script_quick(tmp_path):
    """experiments/presets.py on a MuJoCo preset: the rows, the locomotion targets and the peers' budget line."""
    out = tmp_path / "out"
    run_script(tmp_path, "experiments/presets.py", "--preset", "cheetah_vel", "--quick", "--out", str(out),
               timeout=300)
    data = json.loads((out / "cheetah_vel_quick.json").read_text())
    K = compose_cfg(["experiment=cheetah_vel", "algo=memrl"]).inner.steps
    assert data["preset"] == "cheetah_vel" and data["algos"] == ["memrl", "fomaml", "multitask"] and data["K"] == K
    assert {"random init", "memrl (own adaptation)", "multitask (own adaptation)"} <= set(data["rows"])
    for row in data["rows"].values():
        mean, (lo, hi) = row["sampled_undiscounted_return_mean"], row["sampled_undiscounted_return_ci95"]
        assert len(mean) == K + 1 and all(a <= m <= b for a, m, b in zip(lo, mean, hi))
    targets = {t["key"]: t for t in data["targets"]}
    assert set(targets) == {"i_memrl_above_its_k0", "ii_memrl_above_multitask", "iii_memrl_above_random_init"}
    memrl = data["rows"]["memrl (own adaptation)"]["sampled_undiscounted_return_mean"]
    assert targets["i_memrl_above_its_k0"]["met"] == (memrl[K] > memrl[0])    # the verdict follows the numbers
    assert all(t["clearly"] is None for t in targets.values())                 # one seed: no CI, nothing "clear"
    # equal budgets, and the honest distance to the peers' 80M transitions
    assert len(set(data["budget"]["transitions"])) == 1 and data["budget"]["peers"] == 80_000_000
    assert (out / "cheetah_vel_quick.md").read_text().count("Budget") == 1


@pytest.mark.slow
def test_peers_protocol_and_its_sweep_scripts_quick(tmp_path):
    """experiments/peers_protocol.py: a row per method and its random init at k = 0, 1 and its own K, the peers'
    figure on point_nav, equal sampled transitions; point_nav_sweep.py: a row per setting and the best named."""
    out = tmp_path / "out"
    run_script(tmp_path, "experiments/peers_protocol.py", "--quick", "--seeds", "0", "--out", str(out), timeout=300)
    data = json.loads((out / "point_nav_peers_quick.json").read_text())
    assert set(data["table"]) == {"maml_trpo", "random init, adapted as maml_trpo", "memrl",
                                  "random init, adapted as memrl"}
    assert data["table"]["memrl"]["K"] == 2 and set(data["table"]["memrl"]) == {"k0", "k1", "k2", "K"}
    runs = data["runs"]
    assert runs["maml_trpo"][0]["train_transitions"] == runs["memrl"][0]["train_transitions"] > 0
    table = (out / "point_nav_peers_quick_table.md").read_text()
    assert "| maml_trpo |" in table and "-15.8" in table
    assert (out / "point_nav_peers_quick.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    run_script(tmp_path, "experiments/point_nav_sweep.py", "--quick", "--out", str(out), timeout=300)
    sweep = json.loads((out / "point_nav_sweep_quick.json").read_text())
    assert len(sweep["runs"]) == 2 and sweep["best"] in sweep["runs"]


def test_compact_json_is_the_same_data_one_line_per_run():
    from memrl_trl.rundir import compact_json

    data = {"command": "python x.py", "runs": {"a": [{"curve": [[0.0, -87.5], [7.5e5, -45.2]], "k": [0, 1, 2]}]},
            "empty": [], "nan": float("nan"), "seeds": [0, 1, 2], 3: {"nested": [[1, [2]], {"x": None}]}}
    text = compact_json(data)
    back = json.loads(text)
    assert back["runs"] == data["runs"] and back["3"] == data[3] and back["empty"] == [] and back["nan"] != back["nan"]
    lines = text.splitlines()
    # the top two levels one entry per line, each run (level 2) whole on its line
    assert '  "seeds": [0, 1, 2],' in lines and '  "command": "python x.py",' in lines
    assert '    "a": [{"curve": [[0.0, -87.5], [750000.0, -45.2]], "k": [0, 1, 2]}]' in lines
    assert len(lines) == 12 and compact_json(data, expand=0) == json.dumps(data)


def test_the_reproduction_interval_is_one_more_draws(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "experiments"))
    from reproduce import prediction_interval

    # n = 3, mean 2, s = 1: 2 ± t_{0.975, 2} · √(4/3) = 2 ± 4.303 · 1.1547
    low, high = prediction_interval([1.0, 2.0, 3.0])
    assert abs(high - 2 - 4.303 * math.sqrt(4 / 3)) < 1e-9 and abs((low + high) / 2 - 2) < 1e-12


@pytest.mark.slow
def test_reproduce_script_quick(tmp_path):
    out = tmp_path / "rep"
    run_script(tmp_path, "experiments/reproduce.py", "--quick", "--only", "grid_paper", "point_nav_memrl",
               "--out", str(out), timeout=300)
    report = json.loads((out / "reproduce_quick.json").read_text())
    rows = {r["check"]: r for r in report["rows"]}
    assert set(rows) == {"grid_paper", "point_nav_memrl"}
    paper = json.loads((ROOT / "experiments/results/paper_seeds.json").read_text())
    seed0 = paper["table"]["adapted t=120"]["per_seed_per_task"][0]
    assert rows["grid_paper"]["published_seed0"] == pytest.approx(sum(seed0) / len(seed0))
    assert all(r["within_spread"] is None and math.isfinite(r["rerun_seed0"]) for r in rows.values())
    assert "| headline |" in (out / "reproduce_quick.md").read_text()


def test_tuned_baselines_share_the_presets_batches_and_adaptation(monkeypatch):
    """baselines.py --setting tuned (and generalisation.py's baselines) scale iterations by batches, which is fair
    only if every algorithm's batch is MEMRL's: the baselines take the preset itself, not a copy of its values."""
    monkeypatch.syspath_prepend(str(ROOT / "experiments"))
    from baselines import ALGOS, check_equal_batches, overrides_for

    memrl = compose_cfg(overrides_for("memrl", "tuned"))
    cfgs = {a: compose_cfg(overrides_for(a, "tuned")) for a in ALGOS}
    assert check_equal_batches({a: overrides_for(a, "tuned") for a in ALGOS}) == 2 * 40 * 20
    for a, cfg in cfgs.items():
        assert cfg.algo._target_.lower().endswith(a.replace("_", "")), (a, cfg.algo._target_)
        assert (cfg.env.num_trajectories, cfg.policy.hidden, cfg.env.start) == (
            memrl.env.num_trajectories, memrl.policy.hidden, memrl.env.start), a
        assert cfg.estimator.baseline == "leave_one_out" and cfg.algo.meta_optimizer._target_ == "torch.optim.Adam"
        # equal adaptation data: K inner steps for every algorithm
        assert cfg.inner.steps == memrl.inner.steps == 24, a
    # MAML differentiates through plain steps, without the bonus its DiCE surrogate refuses
    assert cfgs["maml"].inner.optimizer is None and cfgs["maml"].estimator.entropy_coeff == 0.0
    assert cfgs["reptile"].algo.epsilon == memrl.algo.alpha and cfgs["fomaml"].algo.alpha == memrl.algo.alpha
    with pytest.raises(ValueError, match="batches differ in size"):
        check_equal_batches({"memrl": ["experiment=tuned"], "maml": ["experiment=tuned", "env.num_trajectories=20"]})


def test_generalisation_names_the_ks_as_spans(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "experiments"))
    from generalisation import _spans

    assert _spans([1, 2, 3, 7, 9, 10]) == "k = 1-3, 7, 9-10"
    assert _spans([5]) == "k = 5" and _spans([]) == ""
