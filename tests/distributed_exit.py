"""``train.py`` for a torchrun job whose test needs each process's own exit code (torchrun reports only the job's).

``torchrun ... tests/distributed_exit.py RECORD_DIR [overrides]``: runs :func:`memrl_trl.cli.main` on the overrides
and writes the process's exit code to ``RECORD_DIR/rank<RANK>`` before exiting with it (a process killed by a
signal writes nothing).
"""

import os
import sys
from pathlib import Path

from memrl_trl.cli import main

if __name__ == "__main__":
    record = Path(sys.argv[1]) / f"rank{os.environ.get('RANK', '0')}"
    code = 0
    try:
        main(sys.argv[2:])
    except SystemExit as err:
        code = err.code if isinstance(err.code, int) else 1
        raise
    finally:
        record.write_text(str(code))
