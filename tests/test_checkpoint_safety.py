"""Loading a checkpoint never runs code from it: every load path refuses a crafted pickle, the format is plain
data that ``torch.load(weights_only=True)`` reads, and checkpoints of format 1 are refused or converted on request."""

import importlib.util
import io
import json
import pickle
import re
import shutil
import sys

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from memrl_trl import checkpoint, evaluate, pickle_scan, trainer
from memrl_trl.checkpoint import (
    FORMAT_VERSION,
    CheckpointError,
    convert_checkpoint,
    load_checkpoint,
    pickle_globals,
    save_checkpoint,
)
from tests.helpers import ROOT, TINY, compose_cfg, without_wall_times

EXACT_TINY = [*TINY, "exact=true", "logger=none"]
TENSOR_GLOBALS = {"collections.OrderedDict", "torch._utils._rebuild_tensor_v2", "torch.FloatStorage",
                  "torch.ByteStorage", "torch.LongStorage"}


class RunsCode:
    """An object whose unpickling runs code: it writes ``marker`` (what a malicious shared checkpoint would do)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return exec, (f"open({self.marker!r}, 'w').write('pwned')",)


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("good_run")
    trainer.train(compose_cfg(EXACT_TINY), out)
    return out


def _ckpt(run_dir):
    return run_dir / "checkpoints" / "last.pt"


def _raw(path):
    """The file's top-level dict as torch's weights-only unpickler reads it with no library-added allowlist."""
    saved = torch.serialization.get_safe_globals()
    torch.serialization.clear_safe_globals()        # tensordict allowlists its own classes when imported
    try:
        return torch.load(path, weights_only=True)
    finally:
        torch.serialization.add_safe_globals(saved)


def _write_crafted(good_run, run_dir, marker, kind="zip2"):
    """A copy of a real checkpoint, format 2, with the payload in place of the meta-optimizer state."""
    state = _raw(_ckpt(good_run))
    state["algo"]["meta_optimizer"] = RunsCode(marker)
    path = _ckpt(run_dir)
    path.parent.mkdir(parents=True)
    if kind == "raw_pickle":       # torch's pre-zip format is a bare pickle: the classic attack on torch.load
        path.write_bytes(pickle.dumps(state))
    else:
        torch.save(state, path, pickle_protocol=2 if kind == "zip2" else 4)
    return path


@pytest.fixture
def crafted(good_run, tmp_path):
    marker = tmp_path / "marker"
    run_dir = tmp_path / "crafted_run"
    return run_dir, _write_crafted(good_run, run_dir, marker), marker


def test_the_payload_runs_code_when_unpickled(tmp_path):
    """Not a vacuous test: applying the payload's reduction (what unpickling it does) writes the marker."""
    marker = tmp_path / "control"
    fn, args = RunsCode(marker).__reduce__()
    fn(*args)
    assert marker.read_text() == "pwned"


def _experiments_changed_settings(monkeypatch):
    """``changed_settings`` of the experiment scripts, which reads a cached run's checkpoint to decide on reuse."""
    monkeypatch.setattr(sys, "path", list(sys.path))       # the scripts put experiments/ on sys.path
    [script] = [p for p in sorted((ROOT / "experiments").glob("*.py")) if "def changed_settings(" in p.read_text()]
    spec = importlib.util.spec_from_file_location(f"experiments_{script.stem}", script)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)     # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module.changed_settings


LOAD_PATHS = ["load_checkpoint", "resume", "evaluate_run", "evaluate_cli", "eval_init", "experiments_changed_settings",
              "convert_trusted"]


@pytest.mark.parametrize("load_path", LOAD_PATHS)
def test_every_load_path_refuses_a_crafted_checkpoint(load_path, crafted, good_run, tmp_path, monkeypatch):
    run_dir, path, marker = crafted
    calls = {
        "load_checkpoint": lambda: load_checkpoint(path),
        "resume": lambda: trainer.train(compose_cfg(EXACT_TINY), run_dir),
        "evaluate_run": lambda: evaluate.evaluate_run(run_dir, ["eval.max_steps=1", "eval.repeats=1"]),
        "evaluate_cli": lambda: evaluate.main([str(run_dir), "eval.max_steps=1", "eval.repeats=1"]),
        "eval_init": lambda: evaluate.evaluate_run(good_run, ["eval.max_steps=1", "eval.repeats=1",
                                                              f"eval.out={tmp_path / 'eval'}", f"eval.init={run_dir}"]),
        "experiments_changed_settings": lambda: _experiments_changed_settings(monkeypatch)(run_dir,
                                                                                     ["experiment=point_nav"]),
        "convert_trusted": lambda: convert_checkpoint(run_dir, trust=True),
    }
    before = path.read_bytes()
    with pytest.raises(CheckpointError, match=rf"refusing to (load|convert) {re.escape(str(path))}: .*builtins\.exec"):
        calls[load_path]()
    assert not marker.exists()
    assert path.read_bytes() == before
    if load_path == "eval_init":
        assert not (tmp_path / "eval").exists()


def test_resume_refusal_names_the_way_to_start_afresh(crafted):
    run_dir, path, marker = crafted
    with pytest.raises(CheckpointError, match=rf"{re.escape(str(path))}.*resume=false or another hydra\.run\.dir"):
        trainer.train(compose_cfg(EXACT_TINY), run_dir)
    assert not marker.exists()


def test_the_convert_command_refuses_without_trust_and_reads_nothing(crafted, capsys):
    run_dir, path, marker = crafted
    with pytest.raises(SystemExit) as exit_info:
        checkpoint.main(["convert", str(path)])
    assert exit_info.value.code == 2
    assert re.search(rf"convert unpickles .*{re.escape(str(path))}.*--trust", capsys.readouterr().err)
    with pytest.raises(CheckpointError, match=rf"converting {re.escape(str(run_dir))}.* --trust"):
        convert_checkpoint(run_dir)
    # with --trust the command still refuses a file that names anything beyond format 1's TensorDict rebuilders
    with pytest.raises(SystemExit) as exit_info:
        checkpoint.main(["convert", str(path), "--trust"])
    assert exit_info.value.code == 1
    assert re.search(rf"refusing to convert {re.escape(str(path))}: .*builtins\.exec", capsys.readouterr().err)
    assert not marker.exists()


@pytest.mark.parametrize("kind", ["zip2", "zip4", "raw_pickle"])
def test_crafted_files_of_every_pickle_kind_are_refused(kind, good_run, tmp_path):
    """Protocol 4 names globals through STACK_GLOBAL; torch's pre-zip format is a bare pickle."""
    marker = tmp_path / "marker"
    path = _write_crafted(good_run, tmp_path / "run", marker, kind)
    want = r"not a torch\.save zip archive" if kind == "raw_pickle" else r"names builtins\.exec"
    with pytest.raises(CheckpointError, match=rf"{re.escape(str(path))}.*{want}"):
        load_checkpoint(path)
    assert not marker.exists()
    if kind != "raw_pickle":
        assert "builtins.exec" in pickle_globals(path)


def test_pickle_globals_resolves_stack_global_through_the_memo():
    """``STACK_GLOBAL`` takes module and name from the stack, here fetched back from the memo."""
    data = pickle.dumps((io.BytesIO, io.BytesIO, RunsCode("x")), protocol=4)
    found = pickle_scan._globals_of(data)
    assert {"_io.BytesIO", "builtins.exec"} <= found


def test_a_checkpoint_is_plain_data_that_torch_weights_only_reads(good_run):
    path = _ckpt(good_run)
    assert pickle_globals(path) <= TENSOR_GLOBALS
    raw = _raw(path)
    assert raw["format_version"] == FORMAT_VERSION == 2
    w = raw["algo"]["w"]
    assert set(w) == {"__tensordict__", "batch_size", "device"} and w["batch_size"] == []
    assert raw["rng"]["torch"].dtype == torch.uint8
    assert raw["config"]["iterations"] == 3 and isinstance(raw["history"], list)
    assert raw["iteration"] == 3 and raw["history"] == json.loads((good_run / "eval_history.json").read_text())


def test_save_then_load_gives_back_the_same_objects(tmp_path):
    torch.manual_seed(0)
    td = TensorDict({"a": torch.randn(3, 2), "sub": TensorDict({"b": torch.arange(6).view(3, 2)}, batch_size=[3, 2])},
                    batch_size=[3])
    param = torch.nn.Parameter(torch.randn(4))
    opt = torch.optim.Adam([param], lr=0.1)
    param.grad = torch.ones(4)
    opt.step()
    state = {"iteration": 7, "td": td, "opt": opt.state_dict(), "rng": torch.get_rng_state(), "none": None,
             "pair": (1, 2.5), "history": [{"x": np.float64(0.25), "n": np.int64(3), "s": "ok"}]}
    save_checkpoint(state, tmp_path / "c.pt")
    back = load_checkpoint(tmp_path / "c.pt")
    assert set(back) == set(state)
    assert isinstance(back["td"], TensorDict) and back["td"].batch_size == torch.Size([3])
    assert back["td"]["sub"].batch_size == torch.Size([3, 2])
    assert (back["td"] == td).all()
    assert torch.equal(back["rng"], state["rng"]) and back["pair"] == (1, 2.5) and back["none"] is None
    assert back["history"] == [{"x": 0.25, "n": 3, "s": "ok"}] and type(back["history"][0]["x"]) is float
    assert back["opt"]["param_groups"][0]["betas"] == (0.9, 0.999)
    # the restored optimizer takes the same next step as the original
    other = torch.nn.Parameter(param.detach().clone())
    opt2 = torch.optim.Adam([other], lr=0.1)
    opt2.load_state_dict(back["opt"])
    for p, o in ((param, opt), (other, opt2)):
        p.grad = torch.full((4,), -2.0)
        o.step()
    assert torch.equal(param, other)


@pytest.mark.parametrize("bad, where", [
    ({"history": [{"x": np.zeros(2)}]}, r"/history\[0\]/x is a numpy\.ndarray"),
    ({"algo": {"w": object()}}, r"/algo/w is a builtins\.object"),
    ({"device": torch.device("cpu")}, r"/device is a torch\.device"),
])
def test_save_refuses_what_a_safe_load_could_not_read_and_keeps_the_old_file(tmp_path, bad, where):
    path = tmp_path / "c.pt"
    save_checkpoint({"iteration": 1}, path)
    before = path.read_bytes()
    with pytest.raises(TypeError, match=rf"checkpoint entry {where}"):
        save_checkpoint(bad, path)
    assert path.read_bytes() == before and list(tmp_path.iterdir()) == [path]


@pytest.mark.parametrize("version, match", [(3, r"format 3: it was written by a newer memrl-trl"),
                                            (None, r"format None: expected format_version 2")])
def test_other_format_versions_are_refused_by_name(tmp_path, version, match):
    path = tmp_path / "c.pt"
    torch.save({"iteration": 1} if version is None else {"iteration": 1, "format_version": version}, path)
    with pytest.raises(CheckpointError, match=rf"{re.escape(str(path))} holds checkpoint {match}"):
        load_checkpoint(path)


def _legacy_copy(good_run, dest):
    """The run's state as checkpoints of format 1 stored it: ``torch.save`` of the state with its TensorDicts."""
    shutil.copytree(good_run, dest)
    torch.save(load_checkpoint(_ckpt(good_run)), _ckpt(dest))
    return _ckpt(dest)


def test_format_1_is_refused_with_the_fix_and_converted_on_request(good_run, tmp_path):
    legacy = _legacy_copy(good_run, tmp_path / "legacy")
    assert {"tensordict._reductions._make_td", "tensordict._td.TensorDict"} <= pickle_globals(legacy)
    fix = re.escape(f"python -m memrl_trl.checkpoint convert {legacy} --trust")
    with pytest.raises(CheckpointError, match=rf"{re.escape(str(legacy))} is a checkpoint of format 1 .*{fix}"):
        load_checkpoint(legacy)
    with pytest.raises(CheckpointError, match=r"format 1 .*resume=false"):
        trainer.train(compose_cfg(EXACT_TINY), tmp_path / "legacy")

    checkpoint.main(["convert", str(tmp_path / "legacy"), "--trust"])        # a run directory: its last.pt
    assert pickle_globals(legacy) <= TENSOR_GLOBALS
    want, got = load_checkpoint(_ckpt(good_run)), load_checkpoint(legacy)
    assert (got["algo"]["w"] == want["algo"]["w"]).all()
    assert torch.equal(got["rng"]["torch"], want["rng"]["torch"])
    assert {k: v for k, v in got.items() if k not in ("algo", "rng")} == \
           {k: v for k, v in want.items() if k not in ("algo", "rng")}


@pytest.mark.slow
def test_a_converted_run_resumes_exactly_as_the_original(good_run, tmp_path):
    _legacy_copy(good_run, tmp_path / "converted")
    convert_checkpoint(tmp_path / "converted", trust=True)
    shutil.copytree(good_run, tmp_path / "original")
    more = [*EXACT_TINY, "iterations=4"]
    a = trainer.train(compose_cfg(more), tmp_path / "original")
    b = trainer.train(compose_cfg(more), tmp_path / "converted")
    assert a["iterations"] == b["iterations"] == 4
    w_a, w_b = (load_checkpoint(_ckpt(tmp_path / d))["algo"]["w"] for d in ("original", "converted"))
    assert (w_a == w_b).all()
    assert without_wall_times(a) == without_wall_times(b)


def _calls(text, needle):
    """The source text of every call ``needle(...)`` in ``text`` (up to its matching parenthesis)."""
    out, start = [], text.find(needle)
    while start != -1:
        depth, i = 0, start + len(needle) - 1
        while i < len(text):
            depth += {"(": 1, ")": -1}.get(text[i], 0)
            if depth == 0:
                break
            i += 1
        out.append(text[start:i + 1])
        start = text.find(needle, i)
    return out


def test_no_code_of_the_project_loads_a_checkpoint_around_the_safe_loader():
    """Library, scripts and notebooks call ``load_checkpoint``; only it (and tests) call ``torch.load``, always
    with ``weights_only=True``."""
    unsafe = "weights_only=" + "False"
    files = [p for d in ("memrl_trl", "experiments", "benchmarks", "notebooks", "examples", "tests")
             for p in (ROOT / d).rglob("*") if p.suffix in (".py", ".ipynb")] + list(ROOT.glob("*.py"))
    assert any(p.suffix == ".ipynb" for p in files)
    for p in files:
        text = p.read_text()
        assert unsafe not in text, p
        for call in _calls(text, "torch." + "load("):
            assert "weights_only=True" in call, (p, call)
            rel = p.relative_to(ROOT).as_posix()
            assert rel == "memrl_trl/checkpoint.py" or rel.startswith("tests/"), (p, call)
