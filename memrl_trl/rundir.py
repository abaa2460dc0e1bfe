"""A run directory that one process owns at a time, whose files are always whole.

* :class:`RunLock`: an exclusive ``flock`` on ``<run dir>/.memrl.lock``, held for the whole run. A second run in
  the same directory is refused at once with :class:`RunDirBusy`, which names the holder (pid, host, start).
  The operating system releases the lock when its process ends, however it ends (``kill -9`` included), so a
  lock is never stale. The file names its holder while it is held and is emptied when the run ends.
* :func:`archive_outputs`: a fresh start in a directory that holds an earlier run moves that run's outputs to
  ``previous/<time>/`` instead of appending to its metrics or overwriting its checkpoint.
* :func:`write_text` and :func:`write_json`: written to a temporary file in the same folder, then renamed over
  the target, so a reader (or a kill) sees the old file or the new one, never half of one. JSON never holds the
  bare ``NaN``/``Infinity`` tokens that are not JSON: a non-finite number is written as ``null``.
* :func:`truncate_csv_logs`: on resume, every ``step,value`` CSV keeps exactly one row per step up to the
  checkpoint's iteration, so a resumed run logs no step twice and misses none.
"""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import tempfile
import time
from pathlib import Path

from memrl_trl.checkpoint import remove_stale_temp_files

try:
    import fcntl
except ImportError:                # not on POSIX: runs are not locked (a warning says so)
    fcntl = None

__all__ = ["LOCK_NAME", "RUN_OUTPUTS", "RunDirBusy", "RunLock", "archive_outputs", "clean_temp_files", "compact_json",
           "json_safe", "truncate_csv_logs", "write_json", "write_text", "config_changes", "describe_changes"]

log = logging.getLogger(__name__)

LOCK_NAME = ".memrl.lock"
#: what a run writes in its directory, with what the CLI records there (``.hydra/``, ``train.log``) and what
#: ``python -m memrl_trl.evaluate`` writes by default (``eval/``); a fresh start archives these
RUN_OUTPUTS = ("checkpoints", "metrics", "figures", "summary.json", "eval_history.json", "config_history.json",
               "eval", ".hydra", "train.log")
_TMP_SUFFIX = ".tmp"


class RunDirBusy(RuntimeError):
    """Another process holds the run directory's lock; the message names it."""


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def ordinary_permissions(path: str | os.PathLike) -> None:
    """Give ``path`` the permissions a plain ``open(path, "w")`` would have (``tempfile`` makes files 0600)."""
    os.chmod(path, 0o666 & ~_umask())


class RunLock:
    """An exclusive lock on a run directory, as a context manager.

    Args:
        run_dir: the run directory (it must exist).

    Raises:
        RunDirBusy: on entry, when another process (or another ``train`` call in this one) holds the lock.
    """

    def __init__(self, run_dir: str | os.PathLike):
        self.path = Path(run_dir) / LOCK_NAME
        self._fd: int | None = None

    def __enter__(self) -> RunLock:
        if fcntl is None:
            log.warning("this platform has no fcntl: %s is not locked against a second run", self.path.parent)
            return self
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise RunDirBusy(f"the run directory {self.path.parent} is in use by {self.holder()}; a second run "
                             f"there would write every metric twice and mix the two runs' checkpoints. Wait for "
                             f"it to end (or stop it), or pass another hydra.run.dir.") from None
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                 "since": time.strftime("%Y-%m-%d %H:%M:%S")}).encode())
        self._fd = fd
        return self

    def holder(self) -> str:
        """``pid N on host H (since T)``, as the holder wrote it into the lock file."""
        try:
            info = json.loads(self.path.read_text() or "{}")
        except (OSError, ValueError):
            info = {}
        if "pid" not in info:
            return "another process (it has not written its pid yet)"
        return f"pid {info['pid']} on host {info.get('host', '?')} (since {info.get('since', '?')})"

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            # the file names its holder only while held: a command that took the lock and was refused (or a run
            # that ended) leaves it as it found it, empty
            os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


# ---------------------------------------------------------------------------------------------------------------
# whole files


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (a temporary file in the same folder, then a rename)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=_TMP_SUFFIX)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        ordinary_permissions(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def json_safe(obj):
    """``obj`` with every non-finite float replaced by ``None`` (JSON has no NaN or Infinity)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def write_json(path: str | os.PathLike, obj, **kwargs) -> None:
    """``json.dumps(obj)`` written atomically; non-finite numbers become ``null``, so the file is valid JSON."""
    write_text(path, json.dumps(json_safe(obj), allow_nan=False, **kwargs))


def compact_json(obj, expand: int = 2, _depth: int = 0) -> str:
    """``obj`` as JSON with the top ``expand`` levels of dicts and lists one entry per line and everything deeper on
    one line: one line per run or per table row in a result file, so it stays short and reads well in a diff.

    ``json.loads(compact_json(obj)) == obj`` for JSON data (keys become strings, as with ``json.dumps``)."""
    pad, end = "  " * (_depth + 1), "  " * _depth
    if _depth < expand and isinstance(obj, dict) and obj:
        return "{\n" + ",\n".join(f"{pad}{json.dumps(str(k))}: {compact_json(v, expand, _depth + 1)}"
                                   for k, v in obj.items()) + f"\n{end}}}"
    if _depth < expand and isinstance(obj, (list, tuple)) and any(isinstance(x, (dict, list, tuple)) for x in obj):
        return "[\n" + ",\n".join(pad + compact_json(x, expand, _depth + 1) for x in obj) + f"\n{end}]"
    return json.dumps(obj)


def clean_temp_files(run_dir: str | os.PathLike) -> list[Path]:
    """Remove the temporary files that a process killed mid-write left behind (SIGKILL cannot be caught).

    Only this module's and :func:`~memrl_trl.checkpoint.save_checkpoint`'s temporary files are touched. Call it
    while holding the run's :class:`RunLock`: another run's writes in progress would look the same.
    """
    run_dir = Path(run_dir)
    removed = remove_stale_temp_files(run_dir / "checkpoints" / "last.pt")
    for folder, pattern in ((run_dir, ".*" + _TMP_SUFFIX), (run_dir / "metrics", "**/.*" + _TMP_SUFFIX)):
        for f in folder.glob(pattern) if folder.is_dir() else ():
            if f.is_file():
                f.unlink(missing_ok=True)
                removed.append(f)
    if removed:
        log.info("removed %d temporary file(s) left by an interrupted write: %s", len(removed),
                 ", ".join(str(f) for f in removed))
    return removed


# ---------------------------------------------------------------------------------------------------------------
# fresh starts and resumes


def _holds_a_run(run_dir: Path) -> bool:
    metrics = run_dir / "metrics"
    return ((run_dir / "checkpoints" / "last.pt").exists() or (metrics.is_dir() and any(metrics.rglob("*.csv")))
            or any((run_dir / name).exists() for name in ("summary.json", "eval_history.json",
                                                          "config_history.json")))


def archive_outputs(run_dir: str | os.PathLike) -> Path | None:
    """Move an earlier run's outputs (:data:`RUN_OUTPUTS`) to ``previous/<time>/``; the folder, or None.

    Nothing moves when the directory holds no earlier run (no checkpoint, CSV metrics, summary or histories).
    """
    run_dir = Path(run_dir)
    if not _holds_a_run(run_dir):
        return None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    dest = run_dir / "previous" / stamp
    n = 1
    while dest.exists():
        n += 1
        dest = run_dir / "previous" / f"{stamp}-{n}"
    dest.mkdir(parents=True)
    moved = [name for name in RUN_OUTPUTS if (run_dir / name).exists()]
    for name in moved:
        os.replace(run_dir / name, dest / name)
    log.warning("a fresh start in %s, which held an earlier run: moved its %s to %s", run_dir, ", ".join(moved),
                dest)
    return dest


def truncate_csv_logs(root: str | os.PathLike, last_step: int) -> None:
    """Keep, in every ``step,value`` CSV under ``root``, one row per step ``<= last_step`` (the last written).

    Rows after the checkpoint belong to iterations that the resumed run computes again; a row that does not
    parse (a write cut by a kill) is dropped. Each file is rewritten atomically.
    """
    for f in Path(root).rglob("*.csv"):
        rows: dict[int, str] = {}
        for line in f.read_text().splitlines():
            head, _, value = line.partition(",")
            try:
                step = int(head)
                float(value)
            except ValueError:
                continue
            if step <= last_step:
                rows[step] = line
        write_text(f, "".join(rows[s] + "\n" for s in sorted(rows)))


def _flatten(node, prefix: str = "") -> dict:
    out = {}
    for key, value in node.items():
        if isinstance(value, dict) and value:
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


_ABSENT = "<absent>"


def config_changes(saved: dict, now: dict) -> dict[str, dict]:
    """Every dotted key whose value differs between two configs (the config history's entries):
    ``{"inner.beta": {"from": 0.02, "to": 0.05}, ...}``."""
    a, b = _flatten(saved), _flatten(now)
    return {k: {"from": a.get(k, _ABSENT), "to": b.get(k, _ABSENT)} for k in sorted(set(a) | set(b))
            if a.get(k, _ABSENT) != b.get(k, _ABSENT)}


def describe_changes(changes: dict) -> str:
    """``config_changes`` as one line, e.g. ``inner.beta: 0.02 -> 0.05``."""
    return ", ".join(f"{k}: {v['from']!r} -> {v['to']!r}" for k, v in changes.items()) or "none"
