"""Meta-train a policy: `python train.py [overrides]`, or a sweep with `python train.py -m algo.lam=0.5,1,2`.

The same command as `memrl-train` and `python -m memrl_trl` (memrl_trl/cli.py: the exit codes, 0 done, 2 refused
input, 3 diverged, 130 / 143 interrupted, and where the configs come from), run from a checkout with the
repository's conf/.
"""

from memrl_trl.cli import main

if __name__ == "__main__":
    main()
