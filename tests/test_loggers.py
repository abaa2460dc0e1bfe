"""Every ``logger=`` option writes real files under ``<run dir>/metrics/`` holding the run's scalars.

Each backend runs a tiny training through :func:`memrl_trl.trainer.train` and is read back with the backend's own
reader (CSV text, TensorBoard's EventAccumulator, MLflow's client, W&B's offline record log); the logged
evaluation scalars must equal the run's ``eval_history.json``, which the trainer writes by another path. TensorBoard
and MLflow are also killed (SIGKILL) two steps past a checkpoint and resumed: every step ends up logged once.
"""

import json
import math
import multiprocessing
import os
import signal
import struct
import sys
import time

import pytest

from memrl_trl import trainer
from memrl_trl.checkpoint import load_checkpoint
from memrl_trl.loggers import INSTALL_HINT, MLFLOW_RUN, build_logger, flat_hparams
from tests.helpers import compose_cfg

SMALL = ["iterations=2", "eval_interval=2", "env.num_trajectories=2", "inner.steps=1", "progress=false"]
EVAL_TAG = "eval/normalized_adapted_return"


def _train(tmp_path, logger, *extra):
    cfg = compose_cfg([*SMALL, f"logger={logger}", *extra])
    out = tmp_path / "run"
    trainer.train(cfg, out)
    history = json.loads((out / "eval_history.json").read_text())
    expected = {entry["iteration"]: entry["mean"]["normalized_adapted_return"] for entry in history}
    assert sorted(expected) == [0, 2]
    return cfg, out, expected


def test_flat_hparams_gives_dotted_keys_and_scalar_values():
    tree = {"algo": {"lam": 2.0, "inner": {"steps": 8, "adam": True}}, "goal": [[4, 4], [-4, 3]], "opt": None,
            "empty": {}, "name": "abcdefgh"}
    assert flat_hparams(tree, max_chars=6) == {
        "algo.lam": 2.0, "algo.inner.steps": 8, "algo.inner.adam": True, "goal": "[[4...", "opt": "null",
        "empty": "{}", "name": "abc...",
    }


@pytest.mark.slow
def test_csv_logger_writes_step_value_rows_and_the_hparams(tmp_path):
    cfg, out, expected = _train(tmp_path, "csv")
    rows = (out / "metrics" / "scalars" / f"{EVAL_TAG}.csv").read_text().splitlines()
    assert {int(s): float(v) for s, v in (r.split(",") for r in rows)} == expected
    train_rows = (out / "metrics" / "scalars" / "train" / "adapted_return.csv").read_text().splitlines()
    assert [int(r.split(",")[0]) for r in train_rows] == [1, 2]
    hparams = (out / "metrics" / "texts" / "hparams0.txt").read_text().splitlines()
    assert f"algo.lam: {cfg.algo.lam}" in hparams and f"inner.steps: {cfg.inner.steps}" in hparams


@pytest.mark.slow
def test_tensorboard_logger_writes_event_files_with_the_scalars_and_hparams(tmp_path):
    pytest.importorskip("tensorboard", reason="logger=tensorboard needs the tensorboard package ([loggers] extra)")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    cfg, out, expected = _train(tmp_path, "tensorboard")
    events = EventAccumulator(str(out / "metrics"))
    events.Reload()
    logged = {e.step: e.value for e in events.Scalars(EVAL_TAG)}
    assert logged == pytest.approx(expected, rel=1e-6)                  # event files store float32
    assert [e.step for e in events.Scalars("train/adapted_return")] == [1, 2]
    # add_hparams writes its own event file in a timestamped sub-folder
    (sub,) = [d for d in (out / "metrics").iterdir() if d.is_dir()]
    hp_events = EventAccumulator(str(sub))
    hp_events.Reload()
    content = hp_events.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    hparams = plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info.hparams
    assert hparams["algo.lam"].number_value == cfg.algo.lam
    assert hparams["algo._target_"].string_value == cfg.algo._target_


def _wandb_records(path):
    """The protobuf records of a W&B offline ``run-<id>.wandb`` file (a LevelDB-style log of 32 KiB blocks)."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    ident, _magic, _version = struct.unpack("<4sHB", data[:7])
    assert ident == b":W&B"
    block, pos, pending = 32768, 7, b""
    while pos + 7 <= len(data):
        room = block - pos % block
        if room < 7:                                  # a block's tail too short for a header is padding
            pos += room
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        if kind == 0:
            pos += room
            continue
        chunk, pos = data[pos + 7:pos + 7 + length], pos + 7 + length
        pending = chunk if kind in (1, 2) else pending + chunk        # FULL/FIRST start, MIDDLE/LAST continue
        if kind in (1, 4):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(pending)
            yield record


@pytest.mark.slow            # wandb.init starts W&B's service process: about 5 s
def test_wandb_logger_offline_writes_the_run_under_the_run_dir(tmp_path, monkeypatch):
    pytest.importorskip("wandb", reason="logger=wandb needs the wandb package ([loggers] extra)")
    for var, value in {"WANDB_MODE": "offline", "WANDB_DIR": tmp_path / "wandb_dir", "WANDB_SILENT": "true",
                       "WANDB_CONFIG_DIR": tmp_path / "wandb_config", "WANDB_CACHE_DIR": tmp_path / "wandb_cache",
                       "WANDB_DATA_DIR": tmp_path / "wandb_data", "WANDB_CONSOLE": "off"}.items():
        monkeypatch.setenv(var, str(value))
    cfg, out, expected = _train(tmp_path, "wandb", "logger.mode=offline")
    (log_file,) = (out / "metrics" / "wandb").glob("offline-run-*/run-*.wandb")
    history, config, exit_code = {}, {}, None
    for record in _wandb_records(log_file):
        kind = record.WhichOneof("record_type")
        if kind == "history":
            row = {item.nested_key[0] if item.nested_key else item.key: json.loads(item.value_json)
                   for item in record.history.item}
            for key, value in row.items():
                if "/" in key and not key.endswith("/step"):
                    history.setdefault(key, {})[row[key.rsplit("/", 1)[0] + "/step"]] = value
        elif kind == "config":
            config.update({u.key: json.loads(u.value_json) for u in record.config.update})
        elif kind == "exit":
            exit_code = record.exit.exit_code
    assert history[EVAL_TAG] == pytest.approx(expected, rel=1e-12)
    assert sorted(history["train/adapted_return"]) == [1, 2]
    assert config["algo.lam"] == cfg.algo.lam and config["inner.steps"] == cfg.inner.steps
    assert exit_code == 0                                              # the trainer finished the W&B run


def _mlflow():
    """The mlflow module, or a skip naming the package of the [loggers] extra that is missing."""
    mlflow = pytest.importorskip("mlflow", reason="logger=mlflow needs mlflow-skinny ([loggers] extra)")
    pytest.importorskip("sqlalchemy", reason="MLflow's SQLite store needs sqlalchemy ([loggers] extra)")
    pytest.importorskip("alembic", reason="MLflow's SQLite store needs alembic ([loggers] extra)")
    return mlflow


@pytest.mark.slow            # creating MLflow's SQLite store runs its schema migrations: about 6 s
@pytest.mark.filterwarnings("ignore:The ``noload`` loader strategy is deprecated")     # MLflow's use of SQLAlchemy
def test_mlflow_logger_writes_a_local_store_under_the_run_dir(tmp_path, monkeypatch):
    mlflow = _mlflow()

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    cfg, out, expected = _train(tmp_path, "mlflow")
    uri = f"sqlite:///{out / 'metrics' / 'mlflow.db'}"
    client = mlflow.MlflowClient(tracking_uri=uri)
    (run,) = client.search_runs([client.get_experiment_by_name(cfg.logger.exp_name).experiment_id])
    logged = {m.step: m.value for m in client.get_metric_history(run.info.run_id, EVAL_TAG)}
    assert logged == pytest.approx(expected, rel=1e-12)
    assert [m.step for m in client.get_metric_history(run.info.run_id, "train/adapted_return")] == [1, 2]
    assert run.data.params["algo.lam"] == str(cfg.algo.lam)
    assert run.info.status == "FINISHED"                              # the trainer ended the MLflow run
    assert math.isfinite(run.data.metrics["train/adapted_return"])


@pytest.mark.parametrize("logger, module", [("tensorboard", "tensorboard"), ("wandb", "wandb"),
                                            ("mlflow", "mlflow"), ("mlflow", "alembic")])
def test_a_missing_backend_names_the_extra_to_install(tmp_path, monkeypatch, logger, module):
    monkeypatch.setitem(sys.modules, module, None)                    # `import <module>` now raises ImportError
    with pytest.raises(ImportError, match=rf"logger={logger} .*'{module}'.*memrl-trl\[loggers\]"):
        build_logger(compose_cfg([f"logger={logger}"]), tmp_path)
    assert not (tmp_path / "metrics").exists()                        # refused before anything is written
    assert 'pip install "memrl-trl[loggers]"' == INSTALL_HINT


def test_logger_none_builds_nothing(tmp_path):
    assert build_logger(compose_cfg(["logger=none"]), tmp_path) is None


# ---------------------------------------------------------------------------------------------------------------
# kill -9 two steps past the checkpoint at t = 5 of 10, then resume

FORK = multiprocessing.get_context("fork")
KILLED = ["iterations=10", "eval_interval=5", "checkpoint_interval=5", "env.num_trajectories=2", "inner.steps=1",
          "progress=false"]
TRAIN_TAG = "train/meta_grad_norm"


def _train_until_killed(cfg, out, kill_step: int) -> None:
    """In a forked child: train, and SIGKILL this process right after the metrics of ``kill_step`` are logged
    (flushed first, so that the killed run's files hold the steps that the resumed run computes again)."""
    build = trainer.build_logger

    def build_and_arm(*args, **kwargs):
        logger = build(*args, **kwargs)
        log_metrics = logger.log_metrics

        def log_then_die(metrics, step):
            log_metrics(metrics, step=step)
            if step == kill_step:
                if hasattr(logger.experiment, "flush"):       # TensorBoard's SummaryWriter buffers its events
                    logger.experiment.flush()
                os.kill(os.getpid(), signal.SIGKILL)

        logger.log_metrics = log_then_die
        return logger

    trainer.build_logger = build_and_arm
    trainer.train(cfg, out)


def _kill_and_resume(tmp_path, logger, check_killed):
    """Run to step 7 and SIGKILL (the checkpoint holds t = 5), call ``check_killed(out)``, resume to t = 10;
    returns the run dir and the evaluations ``{t: normalized_adapted_return}`` of eval_history.json."""
    cfg = compose_cfg([*KILLED, f"logger={logger}"])
    out = tmp_path / "run"
    child = FORK.Process(target=_train_until_killed, args=(cfg, out, 7), daemon=True)
    child.start()
    child.join(120)
    assert child.exitcode == -signal.SIGKILL, f"the child ended with {child.exitcode}"
    assert load_checkpoint(out / "checkpoints" / "last.pt")["iteration"] == 5
    check_killed(out)
    trainer.train(cfg, out)
    history = json.loads((out / "eval_history.json").read_text())
    expected = {entry["iteration"]: entry["mean"]["normalized_adapted_return"] for entry in history}
    assert sorted(expected) == [0, 5, 10]
    return cfg, out, expected


@pytest.mark.slow
def test_tensorboard_after_kill_and_resume_holds_every_step_once(tmp_path):
    pytest.importorskip("tensorboard", reason="logger=tensorboard needs the tensorboard package ([loggers] extra)")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    def scalars(out, tag):
        events = EventAccumulator(str(out / "metrics"))
        events.Reload()
        return events.Scalars(tag)

    def killed(out):           # what the killed process left: steps 6 and 7 past the checkpoint
        assert [e.step for e in scalars(out, TRAIN_TAG)] == list(range(1, 8))

    _, out, expected = _kill_and_resume(tmp_path, "tensorboard", killed)
    assert [e.step for e in scalars(out, TRAIN_TAG)] == list(range(1, 11))
    logged = {e.step: e.value for e in scalars(out, EVAL_TAG)}
    assert logged == pytest.approx(expected, rel=1e-6)                  # event files store float32
    assert len(list((out / "metrics").glob("events.out.tfevents.*"))) == 2     # the killed run's, the resumed one's


@pytest.mark.slow            # MLflow's schema migrations: about 6 s
@pytest.mark.filterwarnings("ignore:The ``noload`` loader strategy is deprecated")     # MLflow's use of SQLAlchemy
def test_mlflow_after_kill_and_resume_holds_one_finished_run_with_every_step_once(tmp_path, monkeypatch):
    mlflow = _mlflow()
    from mlflow.entities import ViewType

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("MLFLOW_RUN_ID", raising=False)

    def client(out):
        return mlflow.MlflowClient(tracking_uri=f"sqlite:///{out / 'metrics' / 'mlflow.db'}")

    killed_run = {}

    def killed(out):           # one run, still RUNNING, with steps 6 and 7 past the checkpoint
        c = client(out)
        (run,) = c.search_runs([c.get_experiment_by_name("memrl-trl").experiment_id])
        assert run.info.status == "RUNNING"
        assert [m.step for m in c.get_metric_history(run.info.run_id, TRAIN_TAG)] == list(range(1, 8))
        assert json.loads((out / MLFLOW_RUN).read_text())["run_id"] == run.info.run_id
        killed_run.update(id=run.info.run_id, name=run.info.run_name)

    cfg, out, expected = _kill_and_resume(tmp_path, "mlflow", killed)
    c = client(out)
    experiment = c.get_experiment_by_name(cfg.logger.exp_name).experiment_id
    (run,) = c.search_runs([experiment])                               # the killed run is no longer listed
    new = run.info.run_id
    assert new != killed_run["id"] and json.loads((out / MLFLOW_RUN).read_text())["run_id"] == new
    assert run.info.status == "FINISHED" and run.info.run_name == killed_run["name"]
    assert [m.step for m in c.get_metric_history(new, TRAIN_TAG)] == list(range(1, 11))
    logged = {m.step: m.value for m in c.get_metric_history(new, EVAL_TAG)}
    assert logged == pytest.approx(expected, rel=1e-12)
    assert len(c.get_metric_history(new, EVAL_TAG)) == 3
    assert run.data.params["algo.lam"] == str(cfg.algo.lam)           # replayed: the resume logs no hparams
    assert run.data.tags["memrl.resumed_from"] == killed_run["id"]
    old = c.get_run(killed_run["id"])
    assert (old.info.status, old.info.lifecycle_stage) == ("KILLED", "deleted")
    assert old.data.tags["memrl.continued_in"] == new
    assert len(c.search_runs([experiment], run_view_type=ViewType.ALL)) == 2


@pytest.mark.slow            # MLflow's schema migrations: about 6 s
@pytest.mark.filterwarnings("ignore:The ``noload`` loader strategy is deprecated")     # MLflow's use of SQLAlchemy
def test_an_mlflow_resume_replays_up_to_the_checkpoint_and_retires_a_cut_short_continuation(tmp_path, monkeypatch):
    """A continuation of run A that died before recording its id (tagged ``memrl.resumed_from=A``) is retired by
    the next resume, which replays A's steps up to the checkpoint, the last value of a step logged twice."""
    mlflow = _mlflow()

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("MLFLOW_RUN_ID", raising=False)
    cfg = compose_cfg(["logger=mlflow"])
    first = build_logger(cfg, tmp_path)
    for step, value in [(1, 1.0), (2, 2.0), (2, 2.5), (3, 3.0)]:
        first.log_scalar("x", value, step=step)
        time.sleep(0.01)                 # MLflow's timestamps are in ms: the later value of step 2 is the later one
    a = first.experiment.info
    mlflow.end_run(status="FAILED")
    c = mlflow.MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'metrics' / 'mlflow.db'}")
    orphan = c.create_run(a.experiment_id, tags={"memrl.resumed_from": a.run_id}).info.run_id
    resumed = build_logger(cfg, tmp_path, resume_step=2)
    new = resumed.experiment.info.run_id
    mlflow.end_run()
    assert [(m.step, m.value) for m in c.get_metric_history(new, "x")] == [(1, 1.0), (2, 2.5)]
    for run_id, status in ((a.run_id, "FAILED"), (orphan, "KILLED")):
        run = c.get_run(run_id)
        assert (run.info.status, run.info.lifecycle_stage) == (status, "deleted")
        assert run.data.tags["memrl.continued_in"] == new
    assert [r.info.run_id for r in c.search_runs([a.experiment_id])] == [new]
    assert json.loads((tmp_path / MLFLOW_RUN).read_text())["run_id"] == new


def test_the_purging_tensorboard_file_sorts_after_a_same_second_file_of_a_higher_pid(tmp_path):
    """Readers take event files in name order; a resume within the stopped run's second (a forked worker's higher
    pid) would otherwise come first, and the old file's steps after it."""
    pytest.importorskip("tensorboard", reason="logger=tensorboard needs the tensorboard package ([loggers] extra)")
    import time
    from types import SimpleNamespace

    from torch.utils.tensorboard import SummaryWriter

    from memrl_trl.loggers import _purge_tensorboard

    # a second ahead and a host name that sorts after any real one: without the wait the new file would sort first
    stopped = tmp_path / f"events.out.tfevents.{int(time.time()) + 1}.~host.99999999.0"
    stopped.write_bytes(b"")
    logger = SimpleNamespace(experiment=SummaryWriter(log_dir=str(tmp_path)))
    _purge_tensorboard(logger, 5, {stopped})
    logger.experiment.close()
    files = sorted(p.name for p in tmp_path.glob("events.out.tfevents.*"))
    assert len(files) == 2 and files[0] == stopped.name
