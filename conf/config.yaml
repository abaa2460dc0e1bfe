# memrl-trl: one meta-training run. Groups mirror constructor arguments; swap any of them from the
# command line (e.g. `python train.py inner=adam algo.lam=1`), sweep with -m.
# How presets compose: a preset (experiment=...) picks an option per group and sets its own values; an explicit
# group choice on the command line (inner=adam, policy=mlp, algo=reptile) replaces the preset's option and takes
# that option's values unchanged; a value override (inner.beta=0.01) changes one value of whatever was chosen.
defaults:
  - env: grid_navigation
  - tasks: paper
  - policy: mlp
  - algo: memrl
  - inner: sgd
  - estimator: paper     # the policy-gradient estimator every algorithm of the run shares (eq. 8-9)
  - evaluator: exact
  - logger: csv
  - regime: none         # which presets' algorithms share values (regime/<regime>.yaml); a preset picks it
  - _self_
  - experiment: tuned     # the recommended grid preset; experiment=paper is the paper's literal values, which are
                          # also the groups' default options above (experiment=none: those options alone)
  # Values that belong to one algorithm within a preset, e.g. MEMRL's K under the peers' one-step inner option.
  # Looked up here rather than as regime-specific algo options: `algo=maml` must keep naming conf/algo/maml.yaml on
  # every preset, and only this list, the primary one, knows ${algo} and ${inner} once the command line and the
  # preset have chosen (in a preset's own defaults list they are not known yet). <algo>.yaml holds algo/estimator
  # values, whatever the inner solver; <inner>_<algo>.yaml holds inner values and applies only under that inner
  # option, so an explicit inner=sgd takes sgd.yaml's values, and inner.steps=N wins over all of them. The regime's
  # values first (shared by its presets), then a preset's own differences; Hydra takes each group@package once,
  # hence two groups, regime/ and per_algo/, each one level of <regime or preset>/<file>.yaml.
  - optional regime@_global_: ${regime}/${algo}
  - optional regime@inner: ${regime}/${inner}_${algo}
  - optional per_algo@_global_: ${experiment}/${algo}
  - optional per_algo@inner: ${experiment}/${inner}_${algo}
  - override hydra/help: memrl   # `train.py --help`: the groups and their options, with examples
  - override hydra/job_logging: memrl   # no log file from Hydra: the run opens train.log once it holds the lock

seed: 0
gamma: 0.99                # discount γ of every task's return J_i
iterations: 120            # meta-iterations T (the paper's Figure 1 shows t = 120)
transitions: null          # or a budget of sampled training transitions (with iterations: null): iterations =
                           # transitions // (batches per iteration x B x D x H), so every algorithm samples as much
eval_interval: 10          # evaluation on the evaluation tasks every N iterations (and at t = 0 and T)
checkpoint_interval: 10    # checkpoints/last.pt every N iterations (and after t = 0, at the end, on SIGINT/SIGTERM)
adapted_return_interval: 1 # train/adapted_return every N iterations (and at T): a batch at θ̃ sampled for that metric
                           # alone, when the algorithm samples none (MAML-TRPO's own is logged every iteration);
                           # its draws have streams of their own, so N changes no training batch and no w
resume: true               # a run dir that holds a checkpoint continues from it; false (or no checkpoint) starts
                           # afresh and moves an earlier run's outputs to previous/<time>/
on_nonfinite: stop         # a NaN/Inf in w, θ̃, a gradient or a loss: stop (exit code 3; the checkpoint keeps the
                           # last finite iteration), or skip that meta-iteration (w stays; 5 in a row stop the run)
progress: true             # tqdm progress bar on stderr
exact: false               # true: inner and outer gradients from the exact DP objective J_i (tabular families)
                           # instead of sampled trajectories, to compare algorithms free of sampling noise
device: cpu                # cpu or cuda[:i]: env, policy, batches and inner updates all live there
sampler_backend: auto      # collector (TorchRL Collector) or direct: the same batches from the same seeds,
                           # without the per-step TensorDict machinery (benchmarks/results/throughput.md); auto:
                           # direct where the env steps directly and the policy is the library's own, else the
                           # Collector (a transformed env, a user's actor, a simulator), logged at the start
num_threads: 1             # torch.set_num_threads: the paper-size nets gain nothing from a second thread,
                           # which stalls whenever the other core is busy (benchmarks/results/throughput.md);
                           # null keeps torch's default
keep_freed_memory: true    # glibc keeps freed memory for reuse (mallopt), so the large tensors of every iteration
                           # are not page-faulted in anew: the same numbers, faster (memrl_trl/allocator.py,
                           # docs/benchmarks.md); false leaves malloc as it is. Process-wide, like num_threads
trust_targets: []          # modules of yours (or single targets) that the saved config of a run this command resumes
                           # may name, beyond memrl_trl, torch.optim/nn/distributions, torchrl and tensordict
                           # (memrl_trl/trust.py); e.g. 'trust_targets=[mymodule]'. Read from this command only,
                           # never from a checkpoint; a target this command's own config names is trusted anyway
dist_timeout: 300          # torchrun jobs: seconds a process waits for the others at a collective (or for a silent
                           # rank 0) before the job ends with exit code 4; rank 0's evaluations do not count

hydra:
  output_subdir: null        # Hydra writes no .hydra/ before the run holds the run dir's lock: the run writes
                             # .hydra/{config,hydra,overrides}.yaml itself, once it holds it (memrl_trl/cli.py)
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}   # each run dir holds its .hydra/overrides.yaml (written by the run)
  job:
    chdir: false
    name: train              # the log is <run dir>/train.log whichever way the run starts (train.py,
                             # memrl-train, python -m memrl_trl)
