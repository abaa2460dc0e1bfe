# TorchRL's MLFlowLogger. Needs mlflow-skinny, sqlalchemy and alembic: pip install "memrl-trl[loggers]" (from a
# clone: pip install -e ".[loggers]"; `make install` does it). With tracking_uri null the run writes a local
# SQLite store, <run dir>/metrics/mlflow.db, and its artifacts to <run dir>/metrics/mlartifacts/ (MLflow 3.10+ no
# longer accepts a plain-folder file: store). Browse it with
#   mlflow ui --backend-store-uri sqlite:///<run dir>/metrics/mlflow.db
# or log to a server instead: logger.tracking_uri=http://host:5000
# metrics/mlflow_run.json records the run's id. A resume starts a new MLflow run that replays the old one's params,
# tags and steps up to the checkpoint, then soft-deletes the old one (KILLED if it was still RUNNING): the
# experiment lists one FINISHED run per run dir, every step once (memrl_trl/loggers.py).
_target_: torchrl.record.loggers.MLFlowLogger
_partial_: true
exp_name: memrl-trl       # the MLflow experiment that holds the run
tracking_uri: null
artifact_location: null   # null: <run dir>/metrics/mlartifacts with the local store, the server's default otherwise
