"""The checkpoint a run resumes from: read by rank 0, checked (its layout, its saved config's targets, its
numbers), and handed to every process of the job.

A refusal says how to start afresh instead (:data:`AFRESH`); :class:`~memrl_trl.run_state.Run` then restores the
state it returns.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase

from memrl_trl.checkpoint import CheckpointError, load_checkpoint
from memrl_trl.distributed import TaskShard
from memrl_trl.trust import UntrustedTarget, check_saved_config
from memrl_trl.validation import all_finite

__all__ = ["AFRESH", "check_finite", "check_layout", "dotted_key", "read_checkpoint"]

AFRESH = "To start this run afresh instead, pass resume=false or another hydra.run.dir (resume=false moves the " \
          "old run to previous/<time>/)."


def dotted_key(key) -> str:
    """A TensorDict key as one dotted string (nested keys are tuples)."""
    return ".".join(key) if isinstance(key, tuple) else str(key)


def check_layout(state, path: Path) -> None:
    """Refuse a loadable file that is not a run's checkpoint (a foreign state, a hand-made file)."""
    problems = []
    if not isinstance(state, dict):
        problems.append(f"its top level is a {type(state).__name__}, not a dict")
        state = {}
    if not isinstance(state.get("iteration"), int) or state["iteration"] < 0:
        problems.append("no integer 'iteration'")
    algo = state.get("algo")
    if not isinstance(algo, dict) or not isinstance(algo.get("w"), TensorDictBase):
        problems.append("no 'algo' entry with the parameters 'w'")
    rng = state.get("rng")
    if not isinstance(rng, dict) or not isinstance(rng.get("torch"), torch.Tensor):
        problems.append("no 'rng' states")
    if not isinstance(state.get("history"), list) or not state.get("history"):
        problems.append("no evaluation 'history'")
    if not isinstance(state.get("config"), dict):
        problems.append("no 'config'")
    if problems:
        raise CheckpointError(f"{path} is not a memrl-trl run checkpoint ({'; '.join(problems)}): a file written "
                              f"by another tool, or by hand. {AFRESH}")


def _tensors(obj, where: str):
    """``(where, tensor)`` for every floating-point tensor under ``obj`` (dicts, lists, TensorDicts)."""
    if isinstance(obj, torch.Tensor):
        if obj.is_floating_point():
            yield where, obj
    elif isinstance(obj, TensorDictBase):
        for key, value in obj.items(True, True):
            yield from _tensors(value, f"{where}[{dotted_key(key)}]")
    elif isinstance(obj, dict):
        for key, value in obj.items():
            yield from _tensors(value, f"{where}/{key}")
    elif isinstance(obj, (list, tuple)):
        for i, value in enumerate(obj):
            yield from _tensors(value, f"{where}[{i}]")


def check_finite(state: dict, path: Path) -> None:
    """Refuse a checkpoint whose algorithm state (w, the meta-optimizer) holds a NaN or Inf: a run never saves a
    non-finite w, so the file was damaged or edited, and resuming would only report a divergence."""
    bad = [where for where, value in _tensors(state["algo"], "algo") if not all_finite(value)]
    if bad:
        more = f" and {len(bad) - 3} more" if len(bad) > 3 else ""
        raise CheckpointError(f"{path} is corrupt: {', '.join(bad[:3])}{more} hold(s) a NaN or Inf, which a run never "
                              f"saves (it keeps the last finite iteration), so the file was damaged or edited. Use "
                              f"another checkpoint. {AFRESH}")


def read_checkpoint(path: Path, shard: TaskShard, resume: bool, trust: tuple[str, ...] = (),
                    chosen: frozenset[str] = frozenset()) -> dict | None:
    """The checkpoint to resume from (``None``: start afresh), read and checked by rank 0 and handed to every
    process, so that the other processes need not see rank 0's files (multi-node jobs); a refusal reaches all.

    Its saved config must name trusted targets only (:func:`~memrl_trl.trust.check_saved_config` with ``trust``,
    the command's ``trust_targets``, and ``chosen``, the targets of the command's own config)."""
    found = None
    if shard.is_writer and resume and path.exists():
        try:
            if not path.is_file():
                raise CheckpointError(f"{path} is a {'folder' if path.is_dir() else 'special file'}, not a checkpoint "
                                      f"file: move it away, or pass the run dir that holds the checkpoint. {AFRESH}")
            try:
                state = load_checkpoint(path)
            except CheckpointError as err:
                raise CheckpointError(f"{err} {AFRESH}") from None
            check_layout(state, path)
            check_saved_config(state["config"], str(path), trust=trust, chosen=chosen)
            check_finite(state, path)
            found = ("state", state)
        except CheckpointError as err:
            found = ("refused", str(err))
        except UntrustedTarget as err:
            found = ("untrusted", f"{err} {AFRESH}")
    found = shard.broadcast(found)
    if found is None:
        return None
    if found[0] in ("refused", "untrusted"):
        raise (CheckpointError if found[0] == "refused" else UntrustedTarget)(found[1])
    return found[1]
