"""Every ``logger=`` option writes real files under ``<run dir>/metrics/`` holding the run's scalars.

Each backend runs a tiny training through :func:`memrl_trl.trainer.train` and is read back with the backend's own
reader (CSV text, TensorBoard's EventAccumulator, MLflow's client, W&B's offline record log); the logged
evaluation scalars must equal the run's ``eval_history.json``, which the trainer writes by another path.
"""

import json
import math
import struct
import sys

import pytest

from memrl_trl import trainer
from memrl_trl.loggers import INSTALL_HINT, build_logger, flat_hparams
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


@pytest.mark.slow            # creating MLflow's SQLite store runs its schema migrations: about 6 s
@pytest.mark.filterwarnings("ignore:The ``noload`` loader strategy is deprecated")     # MLflow's use of SQLAlchemy
def test_mlflow_logger_writes_a_local_store_under_the_run_dir(tmp_path, monkeypatch):
    pytest.importorskip("mlflow", reason="logger=mlflow needs mlflow-skinny ([loggers] extra)")
    pytest.importorskip("sqlalchemy", reason="MLflow's SQLite store needs sqlalchemy ([loggers] extra)")
    pytest.importorskip("alembic", reason="MLflow's SQLite store needs alembic ([loggers] extra)")
    import mlflow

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
