"""MEMRL and the baselines on MAML's 2-D navigation (``experiment=point_nav``), evaluated on held-out goals.

    python experiments/point_nav.py --workers 2          # 3 seeds x 5 algorithms (see --help)
    python experiments/point_nav.py --quick --out /tmp/pn  # a smoke test of the script (tiny sizes, < 1 min)

``python experiments/presets.py --preset point_nav`` with the same arguments: the protocol, the targets and the
outputs (``<out>/point_nav.{json,md,png}``, runs in ``outputs/experiments/point_nav[_quick]/``) are described
there.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from presets import main as _main  # noqa: E402


def main(argv=None) -> dict:
    return _main(["--preset", "point_nav", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    main()
