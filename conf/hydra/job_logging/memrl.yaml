# Hydra's default job logging without its file handler: Hydra would open <run dir>/train.log before the run takes
# the run dir's lock, so a refused or concurrent command would append to another run's log. The run adds the same
# file handler itself once it holds the lock (memrl_trl/cli.py); the console shows everything, as before.
version: 1
formatters:
  simple:
    format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
handlers:
  console:
    class: logging.StreamHandler
    formatter: simple
    stream: ext://sys.stdout
root:
  level: INFO
  handlers: [console]

disable_existing_loggers: false
