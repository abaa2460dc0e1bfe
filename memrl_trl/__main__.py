"""``python -m memrl_trl [overrides]``: the same as ``memrl-train`` (see :mod:`memrl_trl.cli`)."""

from memrl_trl.cli import main

if __name__ == "__main__":
    main()
