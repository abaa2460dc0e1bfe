"""Presets compose as Hydra users expect: the default run is the recommended preset, an explicit group choice on the
command line takes that option's values, a preset changes only what it names, and a multirun over a group gives each
job its option's values (tests/meta/test_algorithms_train.py sweeps the algo group through train.py -m). The expected
values are read from the option files themselves, not from the composed config."""

import inspect

import pytest
import yaml
from hydra.utils import get_class
from omegaconf import OmegaConf

from memrl_trl.cli import compose_config
from tests.helpers import CONF


def raw(*overrides):
    """The config exactly as ``python train.py *overrides`` composes it (no test defaults added)."""
    return compose_config(*overrides)


def option(group: str, name: str) -> dict:
    """The values an option file sets itself (its own keys; inherited ones come from the options it names)."""
    values = yaml.safe_load((CONF / group / f"{name}.yaml").read_text()) or {}
    values.pop("defaults", None)
    return values


def test_the_default_run_is_the_recommended_grid_preset():
    assert raw() == raw("experiment=tuned")
    cfg = raw()
    assert cfg.algo._target_ == "memrl_trl.meta.MEMRL" and list(cfg.tasks.goal) == [[4, 4], [-4, 3], [2, -4]]
    assert (cfg.inner.steps, cfg.inner.beta) == (24, 0.005) and cfg.inner.optimizer._target_ == "torch.optim.Adam"


def test_experiment_none_is_the_groups_default_options_alone():
    cfg = raw("experiment=none")
    assert cfg.inner == raw("experiment=paper").inner and cfg.algo == raw("experiment=paper").algo
    assert cfg.policy.hidden == option("policy", "mlp")["hidden"]


@pytest.mark.parametrize("preset", ["tuned", "paper", None])
def test_an_explicit_inner_choice_takes_its_options_values(preset):
    head = [] if preset is None else [f"experiment={preset}"]
    for name in ("adam", "sgd"):
        inner = raw(*head, f"inner={name}").inner
        assert {k: inner[k] for k in option("inner", name)} == option("inner", name)
    # the reported bug: `inner=adam` ran Adam with the preset's beta instead of adam.yaml's
    assert raw(*head, "inner=adam").inner.beta == option("inner", "adam")["beta"] == 0.05


def test_experiment_tuned_inner_sgd_is_plain_ascent_with_sgds_values():
    inner = raw("experiment=tuned", "inner=sgd").inner
    assert inner.optimizer is None and (inner.steps, inner.beta) == (8, 0.02)


def test_a_value_override_changes_one_value_of_the_presets_option():
    tuned, changed = raw("experiment=tuned").inner, raw("experiment=tuned", "inner.beta=0.01").inner
    assert changed.beta == 0.01 and changed.steps == tuned.steps == 24
    assert changed.optimizer == tuned.optimizer


def test_an_explicit_policy_and_algo_choice_take_their_options_values():
    assert raw("experiment=tuned").policy.hidden == 256
    assert raw("experiment=tuned", "policy=mlp").policy.hidden == option("policy", "mlp")["hidden"] == 64
    algo = raw("experiment=tuned", "algo=memrl").algo
    assert {k: algo[k] for k in option("algo", "memrl") if k != "gamma"} == {
        k: v for k, v in option("algo", "memrl").items() if k != "gamma"}


def test_a_preset_changes_only_what_it_names():
    """Every key where experiment=tuned differs from experiment=none is one the preset or its options name."""
    named = {("iterations",), ("eval_interval",), ("sampler_backend",), ("env", "num_trajectories"), ("env", "start")}
    # the options it picks, with the options they extend (inner/tuned.yaml extends adam.yaml)
    for group, name in (("inner", "tuned"), ("inner", "adam"), ("policy", "mlp_wide"), ("algo", "memrl_tuned"),
                        ("estimator", "tuned")):
        named |= {(group, k) for k in option(group, name)}
    base, tuned = raw("experiment=none"), raw("experiment=tuned")
    a = dict(_leaves(OmegaConf.to_container(base)))
    b = dict(_leaves(OmegaConf.to_container(tuned)))
    changed = {p for p in a.keys() | b.keys() if a.get(p) != b.get(p)}
    assert changed, "the preset changes nothing"
    assert [p for p in changed if not any(p[:len(n)] == n for n in named)] == []


def test_a_family_preset_keeps_its_per_algorithm_inner_only_for_its_own_inner_option():
    assert raw("experiment=point_nav", "algo=memrl").inner.steps == 2        # per_algo/point_nav/peers_memrl
    assert raw("experiment=cheetah_vel", "algo=reptile").inner.steps == 3    # regime/peers/peers_reptile
    assert raw("experiment=ml1_reach", "algo=reptile").inner.steps == 2      # per_algo/ml1_reach/peers_reptile
    assert raw("experiment=point_nav", "algo=maml").inner.steps == 1         # inner/peers.yaml
    for name in ("adam", "sgd"):
        inner = raw("experiment=point_nav", "algo=memrl", f"inner={name}").inner
        assert {k: inner[k] for k in option("inner", name)} == option("inner", name)
    # naming the preset's own inner option changes nothing: the specialisation belongs to that option
    assert raw("experiment=point_nav", "algo=memrl", "inner=peers") == raw("experiment=point_nav", "algo=memrl")


@pytest.mark.parametrize("overrides", [["experiment=point_nav", "algo=memrl"], ["experiment=ml1_reach", "algo=reptile"],
                                       ["experiment=tuned", "algo=maml"]])
def test_a_value_override_wins_over_the_per_algorithm_values(overrides):
    inner = raw(*overrides, "inner.steps=5", "inner.beta=0.03").inner
    assert (inner.steps, inner.beta) == (5, 0.03)
    assert raw("experiment=point_nav", "algo=memrl", "algo.lam=0.5").algo.lam == 0.5


@pytest.mark.parametrize("preset", ["tuned", "plain_step", "tuned_sweep"])
def test_maml_takes_plain_inner_steps_on_the_adam_inner_grid_presets(preset):
    """MAML differentiates through plain steps and refuses an entropy bonus: on the presets whose inner solver is
    Adam (inner/tuned.yaml) it gets the paper's plain solver and no bonus; the other algorithms keep the preset's."""
    cfg = raw(f"experiment={preset}", "algo=maml")
    sgd = option("inner", "sgd")
    assert {k: cfg.inner[k] for k in sgd} == sgd and cfg.estimator.entropy_coeff == 0.0
    tuned = raw(f"experiment={preset}")
    assert cfg.estimator.baseline == tuned.estimator.baseline and cfg.policy == tuned.policy
    assert raw(f"experiment={preset}", "algo=fomaml").inner == tuned.inner
    assert raw(f"experiment={preset}", "algo=maml", "inner=adam").inner.optimizer is not None   # explicit: refused


def test_maml_on_the_default_preset_builds():
    from hydra.utils import instantiate

    from memrl_trl.meta import MAML
    from memrl_trl.trainer import build

    cfg = raw("algo=maml", "iterations=1", "env.num_trajectories=2", "policy.hidden=8", "logger=none")
    parts = build(cfg)
    try:
        assert isinstance(parts.algo, MAML) and parts.algo.inner.optimizer is None
    finally:
        parts.close()
    assert callable(instantiate(cfg.algo))


def _leaves(node, path=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, (*path, k))
    else:
        yield path, node


def _values(path):
    values = yaml.safe_load(path.read_text()) or {}
    values.pop("defaults", None)
    return dict(_leaves(values))


def test_each_per_algorithm_value_is_stated_once():
    """A value that the presets of a regime share lives in regime/<regime>/<file>.yaml once (no two regimes' files
    for an algorithm state the same value), and a preset's per_algo/<preset>/<file>.yaml states only where it
    differs from its regime's."""
    seen = {}
    for path in sorted(CONF.glob("regime/*/*.yaml")):
        for key, value in _values(path).items():
            entry = (path.stem, key, repr(value))
            assert entry not in seen, f"{path.relative_to(CONF)} repeats {seen[entry]}: {key} = {value!r}"
            seen[entry] = path.relative_to(CONF)
    for path in sorted(CONF.glob("per_algo/*/*.yaml")):
        preset = path.parent.name
        regime = yaml.safe_load((CONF / "experiment" / f"{preset}.yaml").read_text())["defaults"]
        (regime,) = [d["override /regime"] for d in regime if isinstance(d, dict) and "override /regime" in d]
        shared = CONF / "regime" / regime / path.name
        shared = _values(shared) if shared.exists() else {}
        for key, value in _values(path).items():
            assert shared.get(key, object()) != value, f"{path.relative_to(CONF)} restates its regime's {key}"


def test_the_conf_tree_is_at_most_three_levels_deep():
    depths = {p.relative_to(CONF): len(p.relative_to(CONF).parts) for p in CONF.rglob("*.yaml")}
    assert max(depths.values()) <= 3, {p: d for p, d in depths.items() if d > 3}


def test_plain_step_is_tuned_with_algorithm_1s_step_8_as_written_on_every_goal_at_once():
    tuned, plain = OmegaConf.to_container(raw("experiment=tuned")), OmegaConf.to_container(raw("experiment=plain_step"))
    assert plain["algo"].pop("meta_optimizer") is None and tuned["algo"].pop("meta_optimizer") is not None
    assert plain["algo"].pop("alpha") * plain["algo"]["lam"] == 0.5
    assert plain["algo"].pop("alpha_final") * plain["algo"]["lam"] == 0.05      # a decay over the last third
    assert plain["algo"].pop("alpha_decay_start") == 0.667
    assert tuned["algo"].pop("alpha_final") is None and tuned["algo"].pop("alpha_decay_start") == 0.0
    assert (plain.pop("iterations"), tuned.pop("iterations")) == (300, 200)
    tuned["algo"].pop("alpha")
    # every goal in every meta-batch (the paper's grid has 3): step 8's pull toward the batch's mean θ̃ spans them all
    assert plain["algo"].pop("meta_batch_size") == len(plain["tasks"]["goal"]) == 3
    assert tuned["algo"].pop("meta_batch_size") == 2
    assert plain == tuned


@pytest.mark.parametrize("preset", ["point_nav", "cheetah_vel", "cheetah_dir", "ml1_reach"])
@pytest.mark.parametrize("algo", ["memrl", "maml", "fomaml", "reptile", "multitask", "maml_trpo"])
def test_every_algorithm_takes_every_key_the_peers_presets_give_it(preset, algo):
    """A preset's algo values are the constructor's arguments: a key the class does not take (MAML-TRPO has no
    meta-optimizer: its step is the trust region's) would fail only when the run is built."""
    cfg = raw(f"experiment={preset}", f"algo={algo}")
    params = inspect.signature(get_class(cfg.algo._target_)).parameters
    takes_any = any(p.kind is p.VAR_KEYWORD for p in params.values())
    extra = {k for k in cfg.algo if not k.startswith("_")} - set(params)
    assert takes_any or not extra, f"experiment={preset} gives algo={algo} keys it does not take: {sorted(extra)}"
