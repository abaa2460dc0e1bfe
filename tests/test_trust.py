"""A saved config never builds code that nobody trusted: every path that loads a run refuses a checkpoint whose
config names a gadget (Hydra would import and call it), naming the key and the target, while real runs, the
package's own configs and a user's explicitly trusted module load as before."""

import importlib.util
import pickle
import re
import subprocess
import sys

import pytest
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import OmegaConf

from memrl_trl import checkpoint, evaluate, trainer
from memrl_trl.checkpoint import load_checkpoint, save_checkpoint
from memrl_trl.trust import LOOKUPS, UntrustedTarget, _walk, check_saved_config, config_targets, trust_names
from memrl_trl.validation import ConfigError, check_run_config
from tests.helpers import CONF, ROOT, TINY, compose_cfg

EXACT_TINY = [*TINY, "exact=true", "logger=none"]
EVAL_FAST = ["eval.max_steps=1", "eval.repeats=1"]
#: the module of a user's own env (written by the user_module fixture)
USER_MODULE = "memrl_user_env_for_trust_tests"


class RunsCode:
    """Unpickling it writes ``marker``: the payload a gadget smuggles in through ``torch.load``."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return exec, (f"open({self.marker!r}, 'w').write('pwned')",)


def gadget(marker) -> dict:
    """The issue's exploit: plain data that Hydra turns into a call of torch.load on BytesIO(<pickle>) without
    weights_only, so that instantiating it unpickles :class:`RunsCode`."""
    payload = pickle.dumps(RunsCode(marker)).hex()
    return {"_target_": "torch.load", "weights_only": False,
            "f": {"_target_": "io.BytesIO",
                  "_args_": [{"_target_": "builtins.bytes.fromhex", "_args_": [payload]}]}}


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("good_run")
    trainer.train(compose_cfg(EXACT_TINY), out)
    return out


def _craft(good_run, run_dir, key, node):
    """A copy of a real run whose saved config has ``node`` at ``key`` (the checkpoint itself stays plain data)."""
    state = load_checkpoint(good_run / "checkpoints" / "last.pt")
    state["config"][key] = node
    path = run_dir / "checkpoints" / "last.pt"
    save_checkpoint(state, path)
    return path


@pytest.fixture
def crafted(good_run, tmp_path):
    marker = tmp_path / "marker"
    run_dir = tmp_path / "crafted_run"
    return run_dir, _craft(good_run, run_dir, "tasks", gadget(marker)), marker


def test_the_gadget_runs_code_when_hydra_builds_it(tmp_path):
    """Not a vacuous test: instantiating the crafted node (what rebuilding the run did) writes the marker."""
    marker = tmp_path / "control"
    with pytest.raises(InstantiationException, match="magic number"):     # torch.load unpickles, then complains
        instantiate(gadget(marker))
    assert marker.read_text() == "pwned"


def _script(name, monkeypatch):
    """An experiments/ script as a module (they put experiments/ on sys.path for their siblings)."""
    monkeypatch.setattr(sys, "path", [str(ROOT / "experiments"), *sys.path])
    spec = importlib.util.spec_from_file_location(f"experiments_{name}", ROOT / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)
    spec.loader.exec_module(module)
    return module


def _exit_code(call) -> int:
    with pytest.raises(SystemExit) as exit_info:
        call()
    return exit_info.value.code


API_PATHS = ["evaluate_run", "evaluate_main", "eval_init", "resume", "first_step_diagnostics",
             "generalisation_evaluate", "presets_evaluate", "presets_changed_settings"]


@pytest.mark.parametrize("load_path", API_PATHS)
def test_every_api_load_path_refuses_an_untrusted_target(load_path, crafted, good_run, tmp_path, monkeypatch):
    run_dir, path, marker = crafted
    out = tmp_path / "eval"
    calls = {
        "evaluate_run": lambda: evaluate.evaluate_run(run_dir, EVAL_FAST),
        "evaluate_main": lambda: evaluate.main([str(run_dir), *EVAL_FAST]),
        "eval_init": lambda: evaluate.evaluate_run(good_run, [*EVAL_FAST, f"eval.out={out}", f"eval.init={run_dir}"]),
        "resume": lambda: trainer.train(compose_cfg([*EXACT_TINY, "iterations=4"]), run_dir),
        "first_step_diagnostics": lambda: _script("first_step_diagnostics", monkeypatch).main([str(run_dir)]),
        "generalisation_evaluate": lambda: _script("generalisation", monkeypatch)._evaluate(
            run_dir, "run", out, "curve", 1, 1, []),
        "presets_evaluate": lambda: _script("presets", monkeypatch).evaluate(run_dir, "eval", "curve", 1, 1),
        "presets_changed_settings": lambda: _script("presets", monkeypatch).changed_settings(
            run_dir, [*EXACT_TINY]),
    }
    before = path.read_bytes()
    with pytest.raises(UntrustedTarget) as err:
        calls[load_path]()
    message = str(err.value)
    assert str(path) in message
    assert "tasks._target_: 'torch.load'" in message
    assert "tasks.f._args_[0]._target_: 'builtins.bytes.fromhex'" in message
    assert "--trust-target" in message
    assert not marker.exists()
    assert path.read_bytes() == before
    assert not out.exists() and not (run_dir / "eval").exists()
    if load_path == "resume":
        assert "resume=false" in message                    # how to start afresh instead
        assert not (run_dir / "metrics").exists() and not (run_dir / "config_history.json").exists()


def test_the_evaluate_command_exits_2_naming_the_key_and_the_target(crafted):
    run_dir, _, marker = crafted
    done = subprocess.run([sys.executable, "-m", "memrl_trl.evaluate", str(run_dir), *EVAL_FAST], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert "tasks._target_: 'torch.load'" in done.stderr and "--trust-target" in done.stderr
    assert not marker.exists()


def test_the_train_command_refuses_to_resume_it_with_exit_2(crafted, monkeypatch, capfd):
    from memrl_trl import cli

    run_dir, _, marker = crafted
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    assert _exit_code(lambda: cli.main([*EXACT_TINY, "iterations=4", f"hydra.run.dir={run_dir}"])) == 2
    # a refused command writes nothing into the run dir (train.log included): the message is on the console
    out = capfd.readouterr()
    assert "tasks._target_: 'torch.load'" in out.out + out.err and "--trust-target mymodule" in out.out + out.err
    assert not marker.exists()


def test_the_convert_command_exits_2_naming_the_key_and_the_target(crafted, tmp_path, capsys):
    """``--trust`` vouches for the pickle, not for the code that rebuilding the run would call."""
    _, path, marker = crafted
    out = tmp_path / "converted.pt"
    assert _exit_code(lambda: checkpoint.main(["convert", str(path), str(out), "--trust"])) == 2
    err = capsys.readouterr().err
    assert "tasks._target_: 'torch.load'" in err and "--trust-target" in err
    assert not marker.exists() and not out.exists()
    with pytest.raises(UntrustedTarget, match=r"tasks\._target_: 'torch\.load'"):
        checkpoint.convert_checkpoint(path, out, trust=True)


def test_a_gadget_under_env_is_refused_by_the_diagnostics_script(good_run, tmp_path, monkeypatch):
    marker = tmp_path / "marker"
    run_dir = tmp_path / "run"
    _craft(good_run, run_dir, "env", {**gadget(marker), "_partial_": True})
    with pytest.raises(UntrustedTarget, match=r"env\._target_: 'torch\.load'"):
        _script("first_step_diagnostics", monkeypatch).main([str(run_dir)])
    assert not marker.exists()


def test_the_saved_configs_own_trust_list_is_not_honoured(good_run, tmp_path):
    marker = tmp_path / "marker"
    run_dir = tmp_path / "run"
    state = load_checkpoint(good_run / "checkpoints" / "last.pt")
    state["config"]["trust_targets"] = ["torch", "io", "builtins"]
    state["config"]["tasks"] = gadget(marker)
    save_checkpoint(state, run_dir / "checkpoints" / "last.pt")
    with pytest.raises(UntrustedTarget, match="torch.load"):
        evaluate.evaluate_run(run_dir, EVAL_FAST)
    with pytest.raises(UntrustedTarget, match="torch.load"):
        trainer.train(compose_cfg([*EXACT_TINY, "iterations=4"]), run_dir)
    assert not marker.exists()


# ---- what is trusted ---------------------------------------------------------------------------------------


def test_a_real_run_loads_evaluates_and_converts(good_run, tmp_path):
    res = evaluate.evaluate_run(good_run, [*EVAL_FAST, f"eval.out={tmp_path / 'eval'}"])
    assert res["steps"] == [0, 1]
    assert (tmp_path / "eval" / "adaptation_curve.json").exists()
    cfg, _ = evaluate.load_run(good_run)
    assert cfg.algo._target_ == "memrl_trl.meta.MEMRL"
    checkpoint.convert_checkpoint(good_run, tmp_path / "copy.pt", trust=True)
    assert load_checkpoint(tmp_path / "copy.pt")["iteration"] == 3


def test_every_target_of_the_packaged_configs_is_trusted():
    """The default prefixes admit every _target_ the project's own configs name (a false refusal would block
    evaluating any run); the examples' plain torch.nn actor too."""
    import yaml

    files = sorted(CONF.rglob("*.yaml")) + sorted((ROOT / "examples" / "conf").rglob("*.yaml"))
    targets = set()
    for f in files:
        targets |= config_targets(yaml.safe_load(f.read_text()) or {})
    targets.discard("examples.velocity_env.VelocityEnv")       # a user's own module: trusted by name below
    assert len(targets) > 20
    lookups = [node for f in files for _, node in _walk(yaml.safe_load(f.read_text()) or {}, "")
               if isinstance(node, dict) and node.get("_target_") in LOOKUPS]
    assert lookups and all("path" in node for node in lookups)              # policy/torchrl_*.yaml's classes
    nodes = [{"_target_": t} for t in sorted(targets - set(LOOKUPS))] + lookups
    check_saved_config({f"node{i}": node for i, node in enumerate(nodes)}, "conf/")
    check_saved_config({"env": {"_target_": "examples.velocity_env.VelocityEnv"}}, "x", trust=["examples"])


@pytest.fixture(scope="module")
def user_module(tmp_path_factory):
    """A user's own module outside the package: a subclass of the grid env, importable by name."""
    folder = tmp_path_factory.mktemp("user_code")
    (folder / f"{USER_MODULE}.py").write_text(
        "from memrl_trl.envs import GridNavigationEnv\n\n\nclass MyGrid(GridNavigationEnv):\n    pass\n")
    sys.path.insert(0, str(folder))
    yield f"{USER_MODULE}.MyGrid"
    sys.path.remove(str(folder))
    sys.modules.pop(USER_MODULE, None)


@pytest.fixture(scope="module")
def user_run(user_module, tmp_path_factory):
    """Fresh training with the user's own target on the command line: the user's choice, never refused."""
    out = tmp_path_factory.mktemp("user_run")
    trainer.train(compose_cfg([*EXACT_TINY, f"env._target_={user_module}"]), out)
    return out


def test_a_users_own_module_loads_once_trusted_by_name(user_run, user_module, tmp_path):
    key = rf"env\._target_: '{re.escape(user_module)}' \(outside the trusted modules\)"
    with pytest.raises(UntrustedTarget, match=rf"{key}.*--trust-target {USER_MODULE}\b"):
        evaluate.evaluate_run(user_run, EVAL_FAST)
    with pytest.raises(UntrustedTarget, match=key):
        evaluate.evaluate_run(user_run, EVAL_FAST, trust_targets=[f"{USER_MODULE}2"])    # whole components only
    res = evaluate.evaluate_run(user_run, [*EVAL_FAST, f"eval.out={tmp_path / 'a'}"], trust_targets=[USER_MODULE])
    assert res["steps"] == [0, 1]
    res = evaluate.main([str(user_run), "--trust-target", USER_MODULE, *EVAL_FAST, f"eval.out={tmp_path / 'b'}"])
    assert res["steps"] == [0, 1]
    res = evaluate.main([str(user_run), *EVAL_FAST, f"--trust-target={user_module}", f"eval.out={tmp_path / 'c'}"])
    assert res["steps"] == [0, 1]
    with pytest.raises(UntrustedTarget, match=key):
        checkpoint.convert_checkpoint(user_run, tmp_path / "x.pt", trust=True)
    assert _exit_code(lambda: checkpoint.main(["convert", str(user_run), str(tmp_path / "x.pt"), "--trust"])) == 2
    assert not (tmp_path / "x.pt").exists()
    checkpoint.main(["convert", str(user_run), str(tmp_path / "y.pt"), "--trust", "--trust-target", USER_MODULE])
    assert load_checkpoint(tmp_path / "y.pt")["iteration"] == 3


def test_resume_trusts_the_targets_of_its_own_command_and_trust_targets(user_run, user_module, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(user_run, run)
    # the same command again: the saved target is the one this command builds
    assert trainer.train(compose_cfg([*EXACT_TINY, "iterations=4", f"env._target_={user_module}"]),
                         run)["iterations"] == 4
    # a command that does not name it refuses the saved config, unless it trusts the module
    with pytest.raises(UntrustedTarget, match=rf"env\._target_: '{re.escape(user_module)}'.*trust_targets"):
        trainer.train(compose_cfg([*EXACT_TINY, "iterations=5"]), run)
    assert trainer.train(compose_cfg([*EXACT_TINY, "iterations=5", f"trust_targets=[{USER_MODULE}]"]),
                         run)["iterations"] == 5


# ---- the check itself ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("target", ["torch.load", "builtins.eval", "builtins.exec", "os.system", "subprocess.Popen",
                                    "io.BytesIO", "pickle.loads", "torch.optimizer", "torch.nn_evil.X",
                                    "hydra.utils.instantiate"])
def test_code_outside_the_trusted_prefixes_is_refused(target):
    with pytest.raises(UntrustedTarget, match=rf"algo\._target_: '{re.escape(target)}' \(outside the trusted"):
        check_saved_config({"algo": {"_target_": target}}, "ckpt")


@pytest.mark.parametrize("target, why", [
    ("memrl_trl.checkpoint.os.remove", r"resolves to posix\.remove|resolves to nt\.remove"),   # a re-exported module
    ("memrl_trl.build.instantiate", r"resolves to hydra\..*outside the trusted modules"),    # a re-exported function
    ("memrl_trl.evaluate.torch.load", "a name that reads files, unpickles"),
    ("tensordict.TensorDict.load_memmap", "a name that reads files, unpickles"),          # unpickles non-tensor fields
    ("tensordict._reductions._make_td", "a private or dunder"),
    ("torch.nn.Module.__setstate__", "a private or dunder"),
    ("memrl_trl.no_such_module.X", "cannot be resolved here"),
])
def test_trusted_prefixes_do_not_admit_what_they_reach(target, why):
    with pytest.raises(UntrustedTarget, match=rf"x\._target_: '{re.escape(target)}' \({why}"):
        check_saved_config({"x": {"_target_": target}}, "ckpt")


def test_targets_given_as_callables_are_checked_where_they_are_defined():
    import os

    import torch

    with pytest.raises(UntrustedTarget, match=r"x\._target_: <built-in function system> \(resolves to "):
        check_saved_config({"x": {"_target_": os.system}}, "ckpt")
    check_saved_config({"x": {"_target_": torch.optim.Adam}}, "ckpt")
    with pytest.raises(UntrustedTarget, match=r"x\._target_: 3 \(not a dotted path but a int\)"):
        check_saved_config({"x": {"_target_": 3}}, "ckpt")


@pytest.mark.parametrize("target", ["torch.optim.Adam", "torch.nn.Linear", "torch.nn.functional.relu",
                                    "memrl_trl.meta.MEMRL", "tensordict.nn.AddStateIndependentNormalScale",
                                    "torchrl.record.loggers.CSVLogger", "torch.distributions.Normal"])
def test_the_librarys_own_targets_are_trusted(target):
    check_saved_config({"algo": {"_target_": target, "_partial_": True}}, "ckpt")


def test_nested_args_partials_and_lists_are_walked():
    config = {"algo": {"meta_optimizer": {
        "_target_": "torch.optim.Adam", "_partial_": True,
        "params": {"_target_": "os.system", "_partial_": True, "_args_": ["true"]},
        "_args_": [[1, {"_target_": "subprocess.Popen"}], {"deep": [{"_target_": "io.BytesIO"}]}]}}}
    with pytest.raises(UntrustedTarget) as err:
        check_saved_config(config, "ckpt")
    message = str(err.value)
    for key, target in (("algo.meta_optimizer.params._target_", "os.system"),
                        ("algo.meta_optimizer._args_[0][1]._target_", "subprocess.Popen"),
                        ("algo.meta_optimizer._args_[1].deep[0]._target_", "io.BytesIO")):
        assert f"{key}: '{target}'" in message
    assert "torch.optim.Adam" not in message
    # a DictConfig is walked the same way
    with pytest.raises(UntrustedTarget, match=r"a\.b\._target_: 'os\.system'"):
        check_saved_config(OmegaConf.create({"a": {"b": {"_target_": "os.system"}}}), "ckpt")


def test_interpolations_are_refused_since_resolving_them_could_build_a_target(monkeypatch):
    decode = "${oc.decode:'{_target_: os.system, _args_: [true]}'}"
    # not a vacuous test: resolving that string gives a node with a target, which a walk before resolving misses
    assert OmegaConf.to_container(OmegaConf.create({"a": decode}), resolve=True)["a"]["_target_"] == "os.system"
    monkeypatch.setenv("MEMRL_TRUST_TEST", "os.system")
    for config, key in (({"a": decode}, "a"), ({"tasks": {"_target_": "${oc.env:MEMRL_TRUST_TEST}"}}, "tasks._target_"),
                        ({"x": {"_args_": ["${tasks}"]}, "tasks": 1}, "x._args_[0]")):
        with pytest.raises(UntrustedTarget, match=rf"{re.escape(key)}: an interpolation"):
            check_saved_config(config, "ckpt")
    check_saved_config({"a": "no interpolation: $HOME {x}"}, "ckpt")


@pytest.mark.parametrize("config", ["tasks: {_target_: os.system, _args_: [true]}", ["a"], 3])
def test_a_saved_config_that_is_no_mapping_is_refused(config):
    """OmegaConf.create parses a string as YAML: a config saved as one could spell any node."""
    if isinstance(config, str):
        assert OmegaConf.create(config).tasks._target_ == "os.system"          # not a vacuous test
    with pytest.raises(UntrustedTarget, match=rf"its config is a {type(config).__name__}, not a mapping"):
        check_saved_config(config, "ckpt")


def test_dotted_distributions_count_as_targets():
    check_saved_config({"policy": {"distribution": "inverse_cdf"}}, "ckpt")
    check_saved_config({"policy": {"distribution": "torch.distributions.Normal"}}, "ckpt")
    with pytest.raises(UntrustedTarget, match=r"policy\.distribution: 'subprocess\.Popen'"):
        check_saved_config({"policy": {"distribution": "subprocess.Popen"}}, "ckpt")


def test_hydras_lookups_are_checked_as_what_they_look_up():
    tanh = {"_target_": "hydra.utils.get_class", "path": "torchrl.modules.TanhNormal"}
    check_saved_config({"policy": {"distribution_class": tanh}}, "ckpt")
    popen = {"_target_": "hydra.utils.get_class", "path": "subprocess.Popen"}
    with pytest.raises(UntrustedTarget, match=r"policy\.distribution_class\.path: 'subprocess\.Popen'"):
        check_saved_config({"policy": {"distribution_class": popen}}, "ckpt")
    with pytest.raises(UntrustedTarget, match=r"policy\.cls\.path: None \(a lookup without a path\)"):
        check_saved_config({"policy": {"cls": {"_target_": "hydra.utils.get_method"}}}, "ckpt")


def test_trust_names_and_chosen_targets():
    assert trust_names(None) == () and trust_names("a.b") == ("a.b",)
    assert trust_names(OmegaConf.create(["a", "b.c."])) == ("a", "b.c.")
    for bad in (["a b"], [3], [""], ["a..b"]):
        with pytest.raises(ValueError, match="trust_targets must be a list of module or target names"):
            trust_names(bad)
    cfg = compose_cfg(EXACT_TINY)
    cfg.trust_targets = ["not a module"]
    with pytest.raises(ConfigError, match="trust_targets"):
        check_run_config(cfg)
    # chosen targets are accepted exactly as written, nothing below them
    check_saved_config({"env": {"_target_": "mine.Env"}}, "ckpt", chosen={"mine.Env"})
    with pytest.raises(UntrustedTarget, match="mine.Env.other"):
        check_saved_config({"env": {"_target_": "mine.Env.other"}}, "ckpt", chosen={"mine.Env"})
    assert "memrl_trl.envs.GridNavigationEnv" in config_targets(compose_cfg(EXACT_TINY))



def test_every_code_path_that_reads_a_saved_config_checks_it():
    """A guard for load paths to come: a file of the project that loads a checkpoint and reads its ``config``
    calls ``check_saved_config`` (or goes through ``evaluate.load_run``, which does)."""
    files = [p for d in ("memrl_trl", "experiments", "benchmarks", "examples")
             for p in (ROOT / d).rglob("*.py")] + list(ROOT.glob("*.py")) + list((ROOT / "notebooks").rglob("*.ipynb"))
    reads_config = re.compile(r"""\[["']config["']\]|\.get\(["']config["']""")
    checked = []
    for p in files:
        text = p.read_text()
        if "load_checkpoint(" in text.replace("def load_checkpoint(", "") and reads_config.search(text):
            assert "check_saved_config(" in text, p
            checked.append(p.relative_to(ROOT).as_posix())
    assert {"memrl_trl/evaluate.py", "memrl_trl/resume.py", "experiments/presets.py"} <= set(checked)
