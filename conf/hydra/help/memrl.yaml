# `python train.py --help` (also memrl-train --help, python -m memrl_trl --help): the groups with their options,
# which Hydra lists from conf/ itself ($APP_CONFIG_GROUPS), so the list cannot go stale. Hydra's own flags: --hydra-help.
app_name: memrl-train
header: |
  ${hydra.help.app_name}: first-order meta-RL with Moreau envelopes (MEMRL) and its baselines, one meta-training run
  per call (a sweep with -m). Usage: python train.py [group=option ...] [key=value ...]
footer: |
  Examples:
    python train.py                                   # experiment=tuned: MEMRL on the paper's grid, tuned
    python train.py experiment=paper algo=maml        # a baseline in the paper's literal setting
    python train.py experiment=point_nav algo=reptile inner.steps=5
    python train.py -m algo=memrl,maml,fomaml,reptile iterations=2
    python train.py experiment=point_nav algo=maml --cfg job   # print the composed config, run nothing
  A preset (experiment=) picks an option per group; a group choice on the command line replaces it with that
  option's values, and key=value changes one value of whatever was chosen. regime/ and per_algo/ are not chosen on
  the command line: the preset picks its regime, and the algorithm its values there (conf/config.yaml says how).
  Docs: docs/usage.md. Hydra's own flags (--cfg, --multirun, --config-dir, ...): --hydra-help.
template: |
  ${hydra.help.header}
  == Groups (group=option) ==
  $APP_CONFIG_GROUPS

  ${hydra.help.footer}
