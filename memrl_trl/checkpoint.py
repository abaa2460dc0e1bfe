"""Checkpoints that load without running code, written atomically.

A checkpoint (``checkpoints/last.pt``) is a ``torch.save`` zip archive of plain data only: tensors, dicts, lists,
tuples, numbers, strings and ``None``, with ``"format_version": 2`` at its top. The trainer's state holds
TensorDicts (w) and optimizer states; :func:`save_checkpoint` stores each TensorDict as
``{"__tensordict__": {key: tensor or nested entry}, "batch_size": [...], "device": str | None}`` and
:func:`load_checkpoint` rebuilds it, so callers save and get back the very objects they had.

Unpickling is safe for files from anywhere: :func:`load_checkpoint` first lists the globals the archive's pickle
names (without unpickling it) and refuses a file that names anything but torch's tensor and storage rebuilders,
then reads it with ``torch.load(..., weights_only=True)``, which rebuilds allowlisted types only. A crafted file
whose pickle would run code is refused with an error that names it. What the data *says* is another matter: the
saved ``config`` is a recipe whose ``_target_`` entries Hydra would import and call when the run is rebuilt, so
every path that builds from it (evaluate, resume, :func:`convert_checkpoint`) first checks it with
:func:`memrl_trl.trust.check_saved_config`; ``load_checkpoint`` itself returns the data unchecked. Checkpoints
written before format 2 pickled TensorDict objects; they are refused too, with the fix:
``python -m memrl_trl.checkpoint convert PATH --trust`` rewrites one in format 2 (see :func:`convert_checkpoint`).

A run interrupted at any moment leaves either the old or the new file, never half of one; a process killed
mid-write (SIGKILL) can leave a temporary ``last.pt*.tmp`` beside it, which :func:`remove_stale_temp_files`
deletes (the trainer does, at the start of a run). The file gets the permissions of an ordinary ``open``.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
from collections.abc import Iterable
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

# CheckpointError and pickle_globals are re-exported: the names callers import from here
from memrl_trl.pickle_scan import LEGACY_GLOBALS, CheckpointError, pickle_globals, unexpected_globals
from memrl_trl.trust import UntrustedTarget, check_saved_config, trust_names

__all__ = ["FORMAT_VERSION", "CheckpointError", "CheckpointWriteError", "convert_checkpoint", "load_checkpoint",
           "pickle_globals", "remove_stale_temp_files", "save_checkpoint"]

log = logging.getLogger(__name__)

#: the checkpoint layout this version of the library writes and reads
FORMAT_VERSION = 2
#: the key that marks a stored TensorDict (a dict of its entries, its batch size and its device)
TD_KEY = "__tensordict__"

_PLAIN = (bool, int, float, str, type(None))


class CheckpointWriteError(OSError):
    """The checkpoint could not be written (a full disk, a file size limit); the previous file was left whole."""


def convert_command(path: str | os.PathLike) -> str:
    return f"python -m memrl_trl.checkpoint convert {path} --trust"


# ---------------------------------------------------------------------------------------------------------------
# plain data <-> the trainer's state


def _to_plain(obj, where: str):
    """``obj`` with every TensorDict replaced by its plain-dict form; anything else but plain data is refused."""
    if isinstance(obj, TensorDictBase):
        entries = {}
        for key, value in obj.items():
            if not isinstance(value, (torch.Tensor, TensorDictBase)):
                raise TypeError(f"checkpoint entry {where}/{key} is a {type(value).__name__} inside a TensorDict; "
                                "a checkpoint stores tensors and nested TensorDicts only.")
            entries[key] = _to_plain(value, f"{where}/{key}")
        return {TD_KEY: entries, "batch_size": list(obj.batch_size),
                "device": None if obj.device is None else str(obj.device)}
    if isinstance(obj, torch.nn.Parameter):
        return obj.data
    if type(obj) is torch.Tensor:
        return obj
    if isinstance(obj, dict):
        if TD_KEY in obj:
            raise TypeError(f"checkpoint entry {where} is a dict with the key {TD_KEY!r}, which marks a stored "
                            "TensorDict; rename that key.")
        out = {}
        for key, value in obj.items():
            if type(key) not in _PLAIN:
                raise TypeError(f"checkpoint entry {where} has a key of type {type(key).__name__}; "
                                "use str or int keys.")
            out[key] = _to_plain(value, f"{where}/{key}")
        return out
    if type(obj) in (list, tuple, torch.Size):
        items = [_to_plain(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        return items if type(obj) is list else tuple(items)
    if type(obj) in _PLAIN:
        return obj
    if type(obj).__module__ == "numpy" and hasattr(obj, "item") and getattr(obj, "ndim", None) == 0:
        return _to_plain(obj.item(), where)     # a NumPy scalar: its Python number, which pickles without numpy
    raise TypeError(f"checkpoint entry {where} is a {type(obj).__module__}.{type(obj).__qualname__}; a checkpoint "
                    "holds tensors, TensorDicts, dicts, lists, tuples, numbers, strings and None only (convert it, "
                    "e.g. with .tolist() or torch.as_tensor, where the state is built).")


def _from_plain(obj, keep_device: bool = True):
    """The inverse of :func:`_to_plain`: stored TensorDicts become TensorDicts again.

    With ``keep_device=False`` (a ``map_location`` moved the tensors) a TensorDict keeps its tensors where they
    were loaded instead of the device it was saved with.
    """
    if isinstance(obj, dict):
        if TD_KEY in obj:
            entries = {key: _from_plain(value, keep_device) for key, value in obj[TD_KEY].items()}
            device = obj.get("device") if keep_device else None
            return TensorDict(entries, batch_size=obj["batch_size"], device=device)
        return {key: _from_plain(value, keep_device) for key, value in obj.items()}
    if isinstance(obj, list):
        return [_from_plain(v, keep_device) for v in obj]
    if isinstance(obj, tuple):
        return tuple(_from_plain(v, keep_device) for v in obj)
    return obj


# ---------------------------------------------------------------------------------------------------------------
# save and load


def save_checkpoint(state: dict, path: str | os.PathLike) -> None:
    """Write ``state`` in checkpoint format 2 to a temporary file in the same folder, then rename it over ``path``.

    Args:
        state: the trainer's state: dicts, lists, tuples, tensors, TensorDicts, numbers, strings and None.
        path: the checkpoint file (its folder is created).

    Raises:
        TypeError: ``state`` holds another type (the message names the entry), which a safe load could not read.
        CheckpointWriteError: the file could not be written (a full disk, a file size limit: torch reports these as
            a ``RuntimeError`` such as ``unexpected pos``); ``path`` keeps the previous checkpoint.
    """
    plain = {**_to_plain(dict(state), ""), "format_version": FORMAT_VERSION}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(plain, f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())      # mkstemp makes files 0600; a checkpoint is an ordinary file
        os.replace(tmp, path)
    except (RuntimeError, OSError) as err:
        Path(tmp).unlink(missing_ok=True)
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        kept = f"{path} was left as it was" if path.is_file() else f"nothing was written to {path}"
        raise CheckpointWriteError(
            f"could not write the checkpoint {path} ({type(err).__name__}: {first}): the disk is full, the file "
            f"size limit was reached or the folder cannot be written; {kept}. Free space (or raise the limit) and "
            f"run the same command again to resume from the last checkpoint.") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def remove_stale_temp_files(path: str | os.PathLike) -> list[Path]:
    """Delete the temporary files (``<name>*.tmp`` beside ``path``) of writes that a kill cut short; the list.

    Call it only while no other process is writing this checkpoint (the trainer holds its run-dir lock).
    """
    path = Path(path)
    if not path.parent.is_dir():
        return []
    stale = [f for f in path.parent.glob(f"{path.name}*.tmp") if f.is_file()]
    for f in stale:
        f.unlink(missing_ok=True)
    return stale


def load_checkpoint(path: str | os.PathLike, map_location=None) -> dict:
    """The state saved by :func:`save_checkpoint`, read without running any code from the file.

    Args:
        path: a checkpoint file (a run's ``checkpoints/last.pt``).
        map_location: passed to ``torch.load`` (e.g. ``"cpu"`` for a run trained on a GPU).

    Returns:
        the saved state, TensorDicts rebuilt (without ``format_version``). Its ``config`` is data as saved: check
        it with :func:`memrl_trl.trust.check_saved_config` before building anything from it.

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointError: the file names globals other than torch's tensor rebuilders (a crafted file, or a
            checkpoint of format 1, which pickled TensorDicts: the message gives the conversion command), is not
            a ``torch.save`` archive, or has another format version.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}; pass a run's checkpoints/last.pt.")
    unexpected = unexpected_globals(pickle_globals(path))
    if unexpected and all(g.startswith("tensordict.") for g in unexpected):
        raise CheckpointError(
            f"{path} is a checkpoint of format 1 (it pickles TensorDict objects: {', '.join(sorted(unexpected))}), "
            f"which this version does not unpickle. If you trust where the file comes from, convert it once with "
            f"`{convert_command(path)}`; otherwise do not load it.")
    if unexpected:
        raise CheckpointError(
            f"refusing to load {path}: its pickle names {', '.join(sorted(unexpected))}, which no memrl-trl "
            f"checkpoint holds (loading it could run code). Nothing was loaded; use a checkpoint written by train.py.")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:
        raise CheckpointError(f"could not load {path} with torch.load(weights_only=True): {err}") from None
    version = state.get("format_version") if isinstance(state, dict) else None
    if version != FORMAT_VERSION:
        if isinstance(version, int) and version > FORMAT_VERSION:
            hint = "it was written by a newer memrl-trl; upgrade memrl-trl to load it"
        else:
            hint = f"expected format_version {FORMAT_VERSION}; pass a checkpoint written by train.py"
        raise CheckpointError(f"{path} holds checkpoint format {version!r}: {hint}.")
    state = _from_plain(state, keep_device=map_location is None)
    del state["format_version"]
    return state


# ---------------------------------------------------------------------------------------------------------------
# format 1 -> format 2


def convert_checkpoint(path: str | os.PathLike, out: str | os.PathLike | None = None, *, trust: bool = False,
                       trust_targets: Iterable[str] = ()) -> Path:
    """Rewrite a checkpoint of format 1 (pickled TensorDicts) in format 2, once, for a file you trust.

    Format-1 files are unpickled with ``torch.load(weights_only=True)`` allowing, beyond torch's tensors, only
    tensordict's ``TensorDict`` and its rebuilder ``_make_td`` (which call ``TensorDict.__setstate__`` on the
    file's data); a file that names any other global is refused before anything is unpickled.

    Args:
        path: the checkpoint, or a run directory (its ``checkpoints/last.pt``).
        out: where to write the converted checkpoint; defaults to ``path`` itself (replaced atomically).
        trust: must be True: you vouch for the file's origin.
        trust_targets: modules beyond the package's own that the saved config may name
            (:func:`~memrl_trl.trust.check_saved_config`): ``--trust`` vouches for the pickle, not for the code
            that rebuilding the run would call, so the config is checked as every loader checks it.

    Returns:
        the path written.

    Raises:
        CheckpointError: ``trust`` is not set, or the file names globals that format-1 checkpoints never held.
        UntrustedTarget: the saved config names a target that is not trusted; nothing was written.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoints" / "last.pt"
    if not trust:
        raise CheckpointError(f"converting {path} unpickles the TensorDict objects it holds; do it only for a file "
                              "you trust, and say so with --trust (trust=True).")
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}; pass a checkpoint file or a run directory.")
    out = path if out is None else Path(out)
    unexpected = unexpected_globals(pickle_globals(path))
    foreign = unexpected - LEGACY_GLOBALS
    if foreign:
        raise CheckpointError(f"refusing to convert {path}: its pickle names {', '.join(sorted(foreign))}, which no "
                              "memrl-trl checkpoint holds (unpickling it could run code). Nothing was loaded.")
    if not unexpected:
        state = load_checkpoint(path)       # already format 2: checks it, and copies it to out
        log.info("%s is already in checkpoint format %d", path, FORMAT_VERSION)
    else:
        from tensordict._reductions import _make_td

        log.warning("unpickling %s (format 1) with TensorDict and _make_td allowed; use this only on trusted files",
                    path)
        with torch.serialization.safe_globals([_make_td, TensorDict]):
            state = torch.load(path, weights_only=True)
        if not isinstance(state, dict) or "algo" not in state:
            raise CheckpointError(f"{path} does not hold a run's state (no 'algo' entry); nothing was written.")
    if "config" in state:
        check_saved_config(state["config"], str(path), trust=trust_names(trust_targets))
    save_checkpoint(state, out)
    log.info("wrote %s in checkpoint format %d", out, FORMAT_VERSION)
    return out


def main(argv: list[str] | None = None) -> None:
    """``python -m memrl_trl.checkpoint convert PATH [OUT] --trust``."""
    parser = argparse.ArgumentParser(prog="python -m memrl_trl.checkpoint", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    conv = sub.add_parser("convert", help="rewrite a format-1 checkpoint (pickled TensorDicts) in format 2")
    conv.add_argument("path", type=Path, help="the checkpoint, or a run directory (its checkpoints/last.pt)")
    conv.add_argument("out", type=Path, nargs="?", default=None, help="where to write it (default: over PATH)")
    conv.add_argument("--trust", action="store_true",
                      help="required: the conversion unpickles the file's TensorDicts; use it on trusted files only")
    conv.add_argument("--trust-target", action="append", default=[], metavar="NAME",
                      help="a module (or target) of yours that the saved config may name (repeatable)")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="[%(levelname)s] %(message)s")
    if not args.trust:
        parser.error(f"convert unpickles the TensorDict objects of {args.path}; run it only on a file you trust, "
                     "and say so with --trust.")
    try:
        convert_checkpoint(args.path, args.out, trust=True, trust_targets=trust_names(args.trust_target,
                                                                                      "--trust-target"))
    except UntrustedTarget as err:          # refused input: memrl_trl.cli.EXIT_REFUSED (2; a support module
        parser.exit(2, f"error: {err}\n")   # imports no part of the CLI)
    except (CheckpointError, FileNotFoundError) as err:
        parser.exit(1, f"error: {err}\n")


if __name__ == "__main__":
    main()
