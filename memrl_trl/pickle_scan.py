"""What a ``torch.save`` archive's pickles would import, read without unpickling them: the first check
:func:`memrl_trl.checkpoint.load_checkpoint` runs on a file from anywhere.

The pickle opcodes are parsed (``pickletools.genops``), never executed; the archive's CRC-32 checksums are checked
too, since ``torch.load`` does not check them.
"""

from __future__ import annotations

import _compat_pickle
import os
import pickletools
import re
import zipfile
from pathlib import Path

__all__ = ["LEGACY_GLOBALS", "TENSOR_GLOBALS", "CheckpointError", "pickle_globals", "unexpected_globals"]

# what torch.save names when it pickles tensors: the rebuilders of tensors and of their storages
TENSOR_GLOBALS = {"collections.OrderedDict", "torch.Size", "torch._utils._rebuild_tensor",
                  "torch._utils._rebuild_tensor_v2", "torch._utils._rebuild_tensor_v3",
                  "torch.storage.UntypedStorage", "torch.storage.TypedStorage"}
_STORAGE = re.compile(r"torch\.(cuda\.)?[A-Za-z0-9]+Storage")
# what checkpoints of format 1 (before this module stored TensorDicts as dicts) name beyond those
LEGACY_GLOBALS = {"tensordict._reductions._make_td", "tensordict._td.TensorDict"}
# pickle opcodes that push a string (the operands of STACK_GLOBAL) or leave the stack as it is
_STRING_OPS = {"UNICODE", "BINUNICODE", "SHORT_BINUNICODE", "BINUNICODE8", "STRING", "BINSTRING", "SHORT_BINSTRING"}
_MEMO_PUT = {"PUT", "BINPUT", "LONG_BINPUT"}
_MEMO_GET = {"GET", "BINGET", "LONG_BINGET"}


class CheckpointError(ValueError):
    """A file that is not a checkpoint this library can load safely; the message names the file and the fix."""


def pickle_globals(path: str | os.PathLike) -> set[str]:
    """The globals (``module.name``) that the pickles of a ``torch.save`` archive would import, without loading it.

    The pickle opcodes are parsed (``pickletools.genops``), never executed. A global that cannot be resolved
    statically (a ``STACK_GLOBAL`` whose operands are computed, an extension-registry code) is reported as
    ``"<unresolved ...>"``, which no allowlist contains.

    Raises:
        CheckpointError: ``path`` is not a zip archive written by ``torch.save``.
    """
    path = Path(path)
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as err:
        size = path.stat().st_size if path.is_file() else None
        what = ("is empty (0 bytes)" if size == 0 else
                f"is not a checkpoint written by memrl-trl, or is truncated ({size} bytes)")
        raise CheckpointError(f"{path} {what}: not a torch.save zip archive ({err}); pass a run's "
                              f"checkpoints/last.pt.") from None
    found: set[str] = set()
    with archive:
        pickles = [n for n in archive.namelist() if n.endswith(".pkl")]
        if not any(n.endswith("data.pkl") for n in pickles):
            raise CheckpointError(f"{path} is a zip archive without a data.pkl, not a checkpoint written by "
                                  "torch.save; pass a run's checkpoints/last.pt.")
        for name in pickles:
            try:
                data = archive.read(name)
            except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:    # a CRC error, a cut member
                raise CheckpointError(f"{path} is corrupt or truncated ({name}: {err}); it cannot be loaded. Use "
                                      "another checkpoint, or start the run afresh.") from None
            try:
                found |= _globals_of(data)
            except Exception as err:       # a malformed pickle: nothing in it is trusted
                found.add(f"<unreadable {name}: {type(err).__name__}>")
        try:                               # torch.load does not check the members' CRC-32: flipped tensor bytes
            bad = archive.testzip()        # would load as silently wrong weights
        except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
            bad = f"? ({err})"
        if bad is not None:
            raise CheckpointError(f"{path} is corrupt or truncated (the checksum of its member {bad} does not match "
                                  "its bytes); it cannot be loaded. Use another checkpoint, or start the run afresh.")
    return found


def _globals_of(data: bytes) -> set[str]:
    found, tail, memo = set(), [], {}
    for op, arg, _ in pickletools.genops(data):
        name = op.name
        if name in ("GLOBAL", "INST"):
            found.add(_python3_name(*arg.split(" ", 1)))
            tail = []
        elif name == "STACK_GLOBAL":
            ok = len(tail) >= 2 and isinstance(tail[-1], str) and isinstance(tail[-2], str)
            found.add(f"{tail[-2]}.{tail[-1]}" if ok else "<unresolved STACK_GLOBAL>")
            tail = []
        elif name in ("EXT1", "EXT2", "EXT4"):
            found.add(f"<unresolved extension code {arg}>")
            tail = []
        elif name in _STRING_OPS:
            tail.append(arg if isinstance(arg, str) else None)
        elif name in _MEMO_GET:
            tail.append(memo.get(arg))
        elif name in _MEMO_PUT:
            memo[arg] = tail[-1] if tail else None
        elif name == "MEMOIZE":
            memo[len(memo)] = tail[-1] if tail else None
        elif name != "FRAME":
            tail = []
    return found


def _python3_name(module: str, name: str) -> str:
    """``module.name`` as Python 3 imports it: pickles of protocol 2 use Python 2's names (``__builtin__.exec``)."""
    module, name = _compat_pickle.NAME_MAPPING.get((module, name), (module, name))
    return f"{_compat_pickle.IMPORT_MAPPING.get(module, module)}.{name}"


def unexpected_globals(found: set[str]) -> set[str]:
    """The globals of ``found`` that are not torch's tensor and storage rebuilders."""
    return {g for g in found if g not in TENSOR_GLOBALS and not _STORAGE.fullmatch(g)}
