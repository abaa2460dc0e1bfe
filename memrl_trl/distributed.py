"""Task-parallel meta-training on ``torch.distributed``: the B tasks of every meta-batch split across processes.

MEMRL is parallel over tasks: each task's inner solve (Algorithm 1, step 6) is independent of the others, and
step 8 needs only mean_i λ(θ̃_i - w). So with N processes (``torchrun --nproc_per_node=N train.py ...``, or
torchrun's multi-node rendezvous, or a SLURM job of N tasks), every process

1. draws the same meta-batch of B tasks (the task sampler's generator is seeded alike everywhere) and keeps its
   contiguous share of it, :attr:`TaskShard.slots` (B/N tasks, the first B mod N processes one more);
2. samples and adapts its own tasks, each on its own random streams (:mod:`memrl_trl.streams`), so a task's
   trajectories do not depend on which process runs it;
3. averages the per-task meta-directions over the whole meta-batch with one all-reduce of |θ| numbers
   (:meth:`TaskShard.mean`), so every process applies the same meta-step and w stays identical everywhere without
   being broadcast. Every algorithm's direction is such a mean: λ(θ̃_i - w) for MEMRL, θ̃_i - w for Reptile,
   ∇J̃_i(θ̃_i) for FO-MAML, ∇_w J̃_i(θ^K_i(w)) for MAML, ∇J̃_i(w) for multi-task PG.

The sums are taken in float64 and rounded to θ's dtype once: sums of float32 terms are then exact whatever the
grouping (in all but extreme cases), so N processes give the bit-identical w of one process (a test checks 1 against
2 processes). Rank 0 alone evaluates and writes the run directory; the trainer (:func:`~memrl_trl.trainer.train`)
reads :func:`process_group_size` and :class:`TaskShard` from here and stays the same loop.

Backends: gloo on CPU, NCCL when the run's ``device`` is CUDA (each process then uses ``cuda:<LOCAL_RANK>``).

Faults. A collective waits at most ``dist_timeout`` seconds (the config key, :data:`DEFAULT_TIMEOUT_S` by default)
for the others, so a stopped or hung process (SIGSTOP, a dead node) ends the job like a dead one: the collective
fails and raises :class:`ProcessGroupLost` (exit code 4). When the group is this module's own
(:func:`init_from_environment`), a :class:`PeerWatch` thread in each process also

* beats every :data:`BEAT_S` seconds in the job's c10d store, so that the other ranks wait for rank 0's
  evaluations, however long, outside any collective (:meth:`TaskShard.wait_for_writer`) and give up only when
  rank 0 has stopped or been silent for ``dist_timeout``;
* tells a SIGTERM that torchrun sends to the remaining processes after one of them failed from a SIGTERM to the
  whole job (:meth:`PeerWatch.lost_peer`: is any other process silent without having been interrupted itself?),
  so that the survivors of a lost process exit with 4 and those of an interrupted job with 143;
* under torchrun, stops this process with SIGTERM when the agent that started it dies (it is then no longer this
  process's parent): the run saves its last complete iteration instead of training on unsupervised.
"""

from __future__ import annotations

import datetime
import logging
import math
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from tensordict import TensorDict, TensorDictBase

from memrl_trl.peer_watch import BEAT_S, PeerWatch, ProcessGroupLost  # re-exported: the names the trainer imports

__all__ = ["BEAT_S", "DEFAULT_TIMEOUT_S", "PeerWatch", "ProcessGroupLost", "TaskShard", "export_submitit_environment",
           "init_from_environment", "launched_world_size", "leave_process_group", "peer_watch", "process_group_size",
           "process_seed", "record_stop", "split"]

log = logging.getLogger(__name__)

#: the default of the config key ``dist_timeout``: how many seconds a process waits for the others at a collective
#: (or for a silent rank 0) before it gives up with :class:`ProcessGroupLost`
DEFAULT_TIMEOUT_S = 300.0
#: this process's watch, while it is in a process group of this module's own
_WATCH: PeerWatch | None = None
#: how many groups this process has joined (the store's prefix: one job may train several times)
_GENERATION = 0


def peer_watch() -> PeerWatch | None:
    """The :class:`PeerWatch` of the process group :func:`init_from_environment` set up; None without one."""
    return _WATCH


def record_stop(err: BaseException) -> None:
    """Record in the job's store why this process's run stops (``err``), for the other processes to read."""
    if _WATCH is None:
        return
    outcome = "interrupted" if isinstance(err, KeyboardInterrupt) else "lost" if isinstance(err, ProcessGroupLost) \
        else type(err).__name__            # e.g. NonFiniteError
    _WATCH.record(outcome)


def process_seed(seed: int, rank: int, iteration: int) -> int:
    """The seed of torch's global generator on process ``rank`` > 0 at ``iteration``: a function of these alone,
    so the draws of a distribution that ignores the task streams differ between processes and resume exactly."""
    from memrl_trl.streams import _key

    return _key(seed, 0x5EED, rank, iteration) % (2**63)


def launched_world_size() -> int:
    """The number of processes a launcher started for this job: ``WORLD_SIZE`` (torchrun, submitit's export), 1
    when absent."""
    try:
        return int(os.environ.get("WORLD_SIZE", "1"))
    except ValueError:
        raise ValueError(f"the environment variable WORLD_SIZE={os.environ['WORLD_SIZE']!r} is not an integer; "
                         f"start the job with torchrun, which sets it.") from None


def export_submitit_environment() -> bool:
    """In a submitit job of several tasks (``hydra/launcher=slurm`` with ``nodes`` or ``tasks_per_node`` > 1), set
    the variables torchrun would (``RANK``, ``WORLD_SIZE``, ``MASTER_ADDR``, ...) from SLURM's, with submitit's own
    ``TorchDistributedEnvironment``; returns whether it did. Nothing happens outside submitit, in a one-task job, or
    when ``WORLD_SIZE`` is already set."""
    if "WORLD_SIZE" in os.environ or "SUBMITIT_EXECUTOR" not in os.environ:
        return False
    try:
        import submitit
        from submitit.helpers import TorchDistributedEnvironment

        if submitit.JobEnvironment().num_tasks <= 1:
            return False
    except (ImportError, RuntimeError):         # no submitit, or not inside one of its jobs
        return False
    # CUDA_VISIBLE_DEVICES stays as it is: init_from_environment picks cuda:<LOCAL_RANK> among the visible devices
    TorchDistributedEnvironment().export(set_cuda_visible_devices=False)
    return True


def process_group_size() -> int:
    """The number of processes of the default process group (1 when none is initialised)."""
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def init_from_environment(device: str = "cpu", timeout_s: float = DEFAULT_TIMEOUT_S) -> bool:
    """Join the process group that torchrun (or ``submitit``'s exported environment) describes.

    Returns ``True`` if this call initialised it (the caller then leaves it with :func:`leave_process_group`);
    ``False`` when the job has one process or a group already exists (its owner set it up, with its own timeout,
    and no :class:`PeerWatch` runs). The backend is NCCL for a CUDA ``device``, gloo otherwise; with NCCL this
    process's CUDA device is ``cuda:<LOCAL_RANK>``. Collectives (and the rendezvous) wait at most ``timeout_s``
    seconds for the other processes.
    """
    global _WATCH, _GENERATION
    if launched_world_size() <= 1 or (dist.is_available() and dist.is_initialized()):
        return False
    if not dist.is_available():
        raise RuntimeError("torch.distributed is not available in this torch build; run one process (python "
                           "train.py) or install a torch with distributed support.")
    missing = [k for k in ("RANK", "MASTER_ADDR", "MASTER_PORT") if k not in os.environ]
    if missing:
        raise RuntimeError(f"WORLD_SIZE={os.environ['WORLD_SIZE']} but {', '.join(missing)} is not set: start "
                           f"several processes with torchrun (torchrun --nproc_per_node=N train.py ...), which "
                           f"sets them all.")
    cuda = str(device).startswith("cuda")
    if cuda:
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    timeout = datetime.timedelta(seconds=float(timeout_s))
    # the rendezvous that init_process_group("env://") would do, to keep the store for the PeerWatch
    store, rank, world_size = next(dist.rendezvous("env://", timeout=timeout))
    dist.init_process_group("nccl" if cuda else "gloo", store=dist.PrefixStore("default_pg", store), rank=rank,
                            world_size=world_size, timeout=timeout)
    _GENERATION += 1
    _WATCH = PeerWatch(dist.PrefixStore(f"memrl/{_GENERATION}", store), rank, world_size, timeout_s,
                       watch_parent="TORCHELASTIC_RUN_ID" in os.environ)
    log.info("process %d of %d joined the %s process group (dist_timeout %g s)", dist.get_rank(),
             dist.get_world_size(), dist.get_backend(), timeout_s)
    return True


def leave_process_group() -> None:
    """Stop the :class:`PeerWatch` and destroy the process group that :func:`init_from_environment` set up."""
    global _WATCH
    if _WATCH is not None:
        _WATCH.close()
        _WATCH = None
    dist.destroy_process_group()


def split(total: int, world_size: int, rank: int) -> tuple[int, int]:
    """Process ``rank``'s contiguous share ``[lo, hi)`` of ``total`` task slots: ``total // world_size`` each, the
    first ``total % world_size`` processes one more."""
    base, extra = divmod(int(total), int(world_size))
    lo = rank * base + min(rank, extra)
    return lo, lo + base + (rank < extra)


#: how many numbers of θ a one-process mean sums at a time (float64 scratch of 512 KiB)
_SLICE = 1 << 16


def _row_sum(rows: torch.Tensor) -> torch.Tensor:
    """The float64 sum over the first dim of ``rows`` ``[n, ...]``, added one row at a time into one float64
    ``[...]`` (a mixed-dtype in-place add casts element by element: no float64 copy of ``rows``)."""
    total = rows[0].to(torch.float64)
    for row in rows[1:]:
        total.add_(row)
    return total


@dataclass(frozen=True)
class TaskShard:
    """This process's share of a meta-batch of ``total`` tasks, and the reductions over the whole meta-batch.

    Args:
        total: B, the tasks of a meta-batch (``algo.meta_batch_size``).
        rank: this process's rank (0 for one process).
        world_size: the number of processes (1: everything here is local and no collective runs).

    Every process must call the reductions in the same order (they are collectives).
    """

    total: int
    rank: int = 0
    world_size: int = 1

    @classmethod
    def of_process_group(cls, total: int) -> TaskShard:
        """The shard of this process in the default process group (the whole batch when there is none)."""
        if process_group_size() == 1:
            return cls(int(total))
        return cls(int(total), dist.get_rank(), dist.get_world_size())

    def __post_init__(self):
        total = self.total
        integral = isinstance(total, int) or (isinstance(total, float) and total.is_integer())
        if isinstance(total, bool) or not integral or total < 1:
            raise ValueError(f"algo.meta_batch_size (B) must be an integer >= 1; got {total!r}.")
        object.__setattr__(self, "total", int(total))
        if self.world_size > self.total:
            raise ValueError(f"algo.meta_batch_size={self.total} tasks cannot be split across {self.world_size} "
                             f"processes (each needs at least one task); run at most {self.total} processes or "
                             f"raise algo.meta_batch_size.")

    @property
    def slots(self) -> range:
        """The meta-batch positions of this process's tasks."""
        return range(*split(self.total, self.world_size, self.rank))

    @property
    def size(self) -> int:
        return len(self.slots)

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_writer(self) -> bool:
        """Whether this process writes the run directory (rank 0)."""
        return self.rank == 0

    def take(self, tasks: TensorDictBase) -> TensorDictBase:
        """This process's tasks of a meta-batch ``[total]``."""
        return tasks[self.slots.start:self.slots.stop]

    def _lost(self, err: RuntimeError) -> ProcessGroupLost:
        return ProcessGroupLost(f"process {self.rank} of {self.world_size} lost the others of this job: {err}. "
                                f"Another process stopped; its own log says why.")

    def _all_reduce(self, flat: torch.Tensor) -> torch.Tensor:
        if self.distributed:
            try:
                dist.all_reduce(flat, op=dist.ReduceOp.SUM)
            except RuntimeError as err:        # gloo: "Connection closed by peer", NCCL: a watchdog error
                raise self._lost(err) from err
        return flat

    def _count(self, rows: int) -> int:
        """The number of tasks a mean divides by: the rows given (one process), or the whole meta-batch."""
        if not self.distributed:
            return rows
        if rows != self.size:
            raise ValueError(f"process {self.rank} holds {self.size} tasks of the meta-batch but was given {rows} "
                             f"per-task values to average; set the sampler's tasks with TaskShard.take(tasks).")
        return self.total

    def mean(self, x: torch.Tensor | TensorDictBase) -> torch.Tensor | TensorDictBase:
        """The mean over the meta-batch's tasks of per-task values ``x`` ``[size, ...]`` (a tensor or a TensorDict
        of them): local float64 sums, one all-reduce, one division and one rounding to ``x``'s dtype. With one
        process, the mean over ``x``'s rows, however many."""
        count = self._count(x.shape[0] if isinstance(x, torch.Tensor) else x.batch_size[0])
        if isinstance(x, torch.Tensor):
            return self._all_reduce(torch.sum(x.detach(), 0, dtype=torch.float64)).div_(count).to(x.dtype)
        keys = list(x.keys(True, True))
        leaves = [x.get(k).detach() for k in keys]
        out = TensorDict(batch_size=[], device=x.device)
        if not self.distributed:
            # one process: the same float64 arithmetic, a slice of θ at a time (along each leaf's first dim, so
            # that a non-contiguous gradient is not copied either): no float64 copy of θ (twice its float32 size)
            # adds to the meta-step's peak memory
            for k, v in zip(keys, leaves):
                mean = torch.empty(v.shape[1:], dtype=v.dtype, device=v.device)
                if v.dim() == 1:
                    mean.copy_(_row_sum(v).div_(count))
                else:
                    step = max(1, _SLICE // max(1, math.prod(v.shape[2:])))
                    for lo in range(0, v.shape[1], step):
                        mean[lo:lo + step] = _row_sum(v[:, lo:lo + step]).div_(count)
                out.set(k, mean)
            return out
        sizes = [v[0].numel() for v in leaves]
        flat = torch.cat([_row_sum(v).reshape(-1) for v in leaves])          # one all-reduce of |θ| numbers
        for k, v, part in zip(keys, leaves, self._all_reduce(flat).div_(count).split(sizes)):
            out.set(k, part.view(v.shape[1:]).to(v.dtype))
        return out

    def scalar_means(self, values: dict[str, torch.Tensor]) -> dict[str, float]:
        """:meth:`mean` of several per-task scalars ``{name: [size]}`` (training metrics), as floats, in one
        all-reduce: with many processes a collective costs its latency, whatever its size."""
        stacked = torch.stack([v.detach().to(torch.float64).reshape(-1) for v in values.values()], 1)
        return dict(zip(values, self.mean(stacked).tolist()))

    def scalar_mean(self, x: torch.Tensor) -> float:
        """:meth:`mean` of per-task scalars ``[size]``, as a float (a training metric)."""
        return self.scalar_means({"x": x})["x"]

    def gather(self, x: torch.Tensor) -> torch.Tensor:
        """Per-task values ``[size, ...]`` of every process, in meta-batch order: ``[total, ...]`` on every process."""
        if not self.distributed:
            return x
        full = torch.zeros(self.total, *x.shape[1:], dtype=torch.float64, device=x.device)
        full[self.slots.start:self.slots.stop] = x.detach().to(torch.float64)
        return self._all_reduce(full).to(x.dtype)

    def post_writer(self, key: str) -> None:
        """Rank 0: tell the others that ``key`` is done (e.g. an evaluation), for :meth:`wait_for_writer`."""
        if self.distributed and self.is_writer and _WATCH is not None:
            _WATCH.post(key)

    def wait_for_writer(self, key: str, check=None) -> None:
        """The other ranks: wait until rank 0 posts ``key`` (:meth:`post_writer`), calling ``check()`` meanwhile,
        outside any collective, so that an evaluation of any length passes; :class:`ProcessGroupLost` once rank 0
        stopped or has been silent for ``dist_timeout``. Without a :class:`PeerWatch` (a group of the caller's
        own) this returns at once and the next collective waits instead."""
        if self.distributed and not self.is_writer and _WATCH is not None:
            _WATCH.wait_for(key, 0, check)

    def broadcast(self, obj):
        """Rank 0's ``obj`` on every process (``obj`` itself with one process)."""
        if not self.distributed:
            return obj
        box = [obj if self.rank == 0 else None]
        try:
            dist.broadcast_object_list(box, src=0)
        except RuntimeError as err:
            raise self._lost(err) from err
        return box[0]
