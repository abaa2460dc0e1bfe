import pytest
from hydra.utils import instantiate
from omegaconf import OmegaConf

from memrl_trl.trainer import build
from tests.helpers import CONF, compose_cfg

GROUPS = {g.name: sorted(p.stem for p in g.glob("*.yaml")) for g in CONF.iterdir() if g.is_dir()}
#: every option a user picks on the command line; regime/ and per_algo/ are picked by the presets and the algorithm
#: (tests/test_composition.py checks them), and the *_sweep presets are run with -m
CASES = [(group, option) for group, options in sorted(GROUPS.items()) for option in options
         if group not in ("per_algo", "regime") and not (group == "experiment" and option.endswith("_sweep"))]


def test_the_config_groups_exist():
    assert {"env", "tasks", "policy", "algo", "inner", "logger", "experiment"} <= set(GROUPS)


#: options that belong to another family than the grid (the default) compose with that family's preset or options
SMALL_SAMPLED = ["policy=gaussian_mlp", "evaluator=sampled", "sampler_backend=collector", "algo.meta_batch_size=1",
                 "env.num_trajectories=1"]
#: cheetah_dir and ml1_reach fit their linear baseline on a task's other trajectories, which needs D >= 2
FAMILY = {
    **dict.fromkeys([("env", "point_navigation"), ("tasks", "point_navigation"), ("policy", "gaussian_mlp")],
                    ["experiment=point_nav"]),
    ("env", "half_cheetah_vel"): ["experiment=cheetah_vel", "algo.meta_batch_size=1", "env.num_trajectories=1",
                                  "tasks.num_eval_tasks=1"],
    ("tasks", "half_cheetah_vel"): ["experiment=cheetah_vel", "algo.meta_batch_size=1", "env.num_trajectories=1",
                                    "tasks.num_eval_tasks=1"],
    ("env", "half_cheetah_dir"): ["experiment=cheetah_dir", "env.num_trajectories=2"],
    ("tasks", "direction"): ["experiment=cheetah_dir", "env.num_trajectories=2"],
    ("env", "ant_dir"): ["tasks=direction", *SMALL_SAMPLED],
    # every Meta-World sub-env costs about 20 MB and 0.2 s to build: one task, one trajectory
    ("env", "metaworld_ml1"): ["tasks=metaworld_ml1", *SMALL_SAMPLED, "tasks.num_eval_tasks=1"],
    ("tasks", "metaworld_ml1"): ["env=metaworld_ml1", *SMALL_SAMPLED, "tasks.num_eval_tasks=1"],
    ("experiment", "ml1_reach"): ["algo.meta_batch_size=1", "env.num_trajectories=2", "tasks.num_eval_tasks=1"],
    # TorchRL's docs actor is continuous (the preset's policy.init belongs to its Gaussian MLP)
    ("policy", "torchrl_actor"): ["experiment=point_nav", "~policy.init"],
}


@pytest.mark.parametrize("group, option", CASES, ids=[f"{g}={o}" for g, o in CASES])
def test_every_config_composes_and_builds(group, option):
    cfg = compose_cfg([f"{group}={option}", *FAMILY.get((group, option), [])])
    OmegaConf.to_container(cfg, resolve=True)           # every interpolation resolves
    if group == "logger":
        if cfg.logger is not None:
            assert callable(instantiate(cfg.logger))
        return
    parts = build(cfg)
    assert parts.train_env.batch_size[0] == cfg.algo.meta_batch_size
    assert parts.eval_env.batch_size[0] == len(parts.eval_tasks)
    parts.close()


def test_experiment_paper_is_the_papers_literal_values():
    cfg = compose_cfg(["experiment=paper"])
    assert (cfg.algo.lam, cfg.algo.alpha, cfg.inner.beta, cfg.gamma) == (2.0, 0.1, 0.02, 0.99)
    assert (cfg.algo.meta_batch_size, cfg.env.num_trajectories, cfg.inner.steps) == (2, 10, 8)
    assert len(cfg.tasks.goal) == 3 and cfg.iterations >= 120 and cfg.env.size == 5
    assert cfg.inner.optimizer is None and cfg.estimator.baseline == "none"
    assert cfg.env.start == "uniform"            # "from some random point" (Section IV)


def test_command_line_overrides_win_over_the_preset():
    cfg = compose_cfg(["algo.lam=0.5", "inner.steps=3"])
    assert cfg.algo.lam == 0.5 and cfg.inner.steps == 3


def test_help_lists_every_group_with_its_options():
    import subprocess
    import sys

    from tests.helpers import ROOT

    out = subprocess.run([sys.executable, "train.py", "--help"], cwd=ROOT, capture_output=True, text=True,
                         check=True, timeout=120).stdout
    lines = dict(line.split(": ", 1) for line in out.splitlines() if ": " in line and " " not in line.split(": ")[0])
    for group, options in GROUPS.items():
        if options and group != "hydra":
            assert lines[group].split(", ") == options, group
    assert "python train.py -m algo=memrl,maml,fomaml,reptile" in out
