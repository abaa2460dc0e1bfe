"""Presets compose as Hydra users expect: the default run is the recommended preset, an explicit group choice on the
command line takes that option's values, a preset changes only what it names, and a multirun over a group gives each
job its option's values (tests/meta/test_algorithms_train.py sweeps the algo group through train.py -m). The expected
values are read from the option files themselves, not from the composed config."""

import pytest
import yaml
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

    def leaves(node, path=()):
        if isinstance(node, dict):
            for k, v in node.items():
                yield from leaves(v, (*path, k))
        else:
            yield path, node

    a = dict(leaves(OmegaConf.to_container(base)))
    b = dict(leaves(OmegaConf.to_container(tuned)))
    changed = {p for p in a.keys() | b.keys() if a.get(p) != b.get(p)}
    assert changed, "the preset changes nothing"
    assert [p for p in changed if not any(p[:len(n)] == n for n in named)] == []


def test_a_family_preset_keeps_its_per_algorithm_inner_only_for_its_own_inner_option():
    assert raw("experiment=point_nav", "algo=memrl").inner.steps == 2        # per_algo_inner/point_nav/peers/memrl
    assert raw("experiment=point_nav", "algo=maml").inner.steps == 1         # inner/peers.yaml
    adam = raw("experiment=point_nav", "algo=memrl", "inner=adam").inner
    assert (adam.steps, adam.beta) == (option("inner", "adam")["steps"], option("inner", "adam")["beta"])


def test_plain_step_is_tuned_with_algorithm_1s_step_8_as_written():
    tuned, plain = OmegaConf.to_container(raw("experiment=tuned")), OmegaConf.to_container(raw("experiment=plain_step"))
    assert plain["algo"].pop("meta_optimizer") is None and tuned["algo"].pop("meta_optimizer") is not None
    assert plain["algo"].pop("alpha") * plain["algo"]["lam"] == 0.5
    tuned["algo"].pop("alpha")
    assert plain == tuned
