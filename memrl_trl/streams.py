"""Per-task random streams: a task's trajectories draw their random numbers from a stream of their own.

A meta-iteration's randomness is what its B tasks' trajectories draw: the policy's actions and the env's resets.
If all B tasks drew from one generator, task i's numbers would depend on how many numbers the tasks before it
drew, so splitting a meta-batch across processes (``torchrun``, :mod:`memrl_trl.distributed`) would change
every trajectory. Here task slot i of iteration t draws from its own stream, keyed by (run seed, t, phase, i)
alone, so the same task gets the same trajectories whichever process runs it and whichever other tasks run
beside it: one process and N processes compute the same meta-step.

The streams are *counter-based* (SplitMix64, Steele, Lea and Flood 2014, "Fast Splittable Pseudorandom Number
Generators"): the n-th number of a draw is a hash of (the slot's key, the slot's draw counter, n), computed for
all slots at once with a few integer kernels, so B streams cost one vectorised draw, not B calls. Each slot has
its own counter, advanced only by the draws that slot takes part in (``rows``), so a partial reset of one task's
sub-envs does not shift another task's numbers.

Who draws from them: while a :class:`TaskStreams` is :func:`active` (the trajectory sampler activates its own
around every batch), the library's action distributions (:class:`~memrl_trl.modules.InverseCDFCategorical`,
:class:`~memrl_trl.modules.distributions.StreamNormal` and
:class:`~memrl_trl.modules.distributions.StreamTanhNormal`) and the library's envs' resets read
:func:`current` and draw ``[num_slots, ...]`` numbers from it; outside, they use torch's generators as usual.
A distribution or env of a user's that ignores the streams still works, on torch's global generator, which
:mod:`memrl_trl.distributed` seeds per process: such runs are reproducible for a given number of processes, but
not identical across process counts.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
from collections.abc import Iterable, Iterator, Sequence

import torch

__all__ = ["PHASES", "TaskStreams", "active", "current", "draw_seed", "isolated_stream", "splitmix64"]

_M64 = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15
_MUL1 = 0xBF58476D1CE4E5B9
_MUL2 = 0x94D049BB133111EB

#: the phases of a meta-iteration that draw trajectories, each on streams of its own: the algorithm's step
#: (every inner and outer batch), and the trainer's batch at θ̃ for the training metrics
PHASES = {"step": 1, "post": 2}


def splitmix64(z: int) -> int:
    """SplitMix64's output function on a Python int (mod 2^64): the reference the tensor version is tested against."""
    z = (z + _GOLDEN) & _M64
    z = ((z ^ (z >> 30)) * _MUL1) & _M64
    z = ((z ^ (z >> 27)) * _MUL2) & _M64
    return z ^ (z >> 31)


def _signed(z: int) -> int:
    """A 64-bit pattern as the int64 value torch stores for it."""
    return z - (1 << 64) if z >= 1 << 63 else z


_MASKS = {s: (1 << (64 - s)) - 1 for s in (11, 27, 30, 31, 40)}


def _shr(z: torch.Tensor, s: int) -> torch.Tensor:
    """Logical right shift of int64 bit patterns (torch's ``>>`` is arithmetic on negative values)."""
    return (z >> s).bitwise_and_(_MASKS[s])


def _mix(z: torch.Tensor) -> torch.Tensor:
    """:func:`splitmix64` on int64 tensors, in place (multiplication wraps mod 2^64, as the reference's ``& _M64``).
    In place because the draws are small: the per-kernel overhead, not the arithmetic, is their cost."""
    z.add_(_signed(_GOLDEN))
    z.bitwise_xor_(_shr(z, 30)).mul_(_signed(_MUL1))
    z.bitwise_xor_(_shr(z, 27)).mul_(_signed(_MUL2))
    return z.bitwise_xor_(_shr(z, 31))


def _key(*parts: int) -> int:
    """A 64-bit key hashed from integers, one SplitMix64 round per part."""
    z = 0
    for part in parts:
        z = splitmix64((z ^ (int(part) & _M64)) & _M64)
    return z


class TaskStreams:
    """One counter-based random stream per task slot: ``[num_slots, *shape]`` draws, row i from slot i's stream.

    Args:
        seed: the run's seed.
        slots: the global indices of the task slots this process runs (a meta-batch's slots ``lo..hi-1``), or
            their number (slots ``0..n-1``).

    :meth:`begin` keys every slot's stream by (seed, ``*key``, slot) and resets its draw counter; the draws
    (:meth:`uniform`, :meth:`normal`, :meth:`integers`) then return row i from slot ``slots[i]``'s stream, so a
    slot's numbers depend on its key and on how many draws it took part in, nothing else.

    >>> s = TaskStreams(seed=0, slots=4)
    >>> s.begin(1)
    >>> whole = s.uniform((3,))
    >>> half = TaskStreams(seed=0, slots=range(2, 4))
    >>> half.begin(1)
    >>> bool((half.uniform((3,)) == whole[2:]).all())
    True
    """

    def __init__(self, seed: int, slots: int | Sequence[int] | range):
        self.seed = int(seed)
        self.slots = tuple(range(int(slots))) if isinstance(slots, int) else tuple(int(s) for s in slots)
        if not self.slots:
            raise ValueError("TaskStreams needs at least one task slot.")
        self._counters = torch.zeros(len(self.slots), dtype=torch.int64)
        self._rows = torch.arange(len(self.slots))
        self.begin()                # usable at once, keyed by (seed, slot); owners re-key them per phase

    @property
    def num_slots(self) -> int:
        return len(self.slots)

    def begin(self, *key: int) -> None:
        """Start every slot's stream afresh, keyed by (seed, ``*key``, slot): e.g. (iteration, phase)."""
        self._keys = torch.tensor([_signed(_key(self.seed, *key, slot)) for slot in self.slots], dtype=torch.int64)
        self._counters.zero_()
        self._draws = 0                 # draws since begin(): no slot's counter has moved further
        self._aligned = True            # every slot has taken part in every draw: all counters equal _draws
        self._blocks: dict[tuple, tuple[int, torch.Tensor, torch.Tensor]] = {}

    def _block(self, n: int, kind: str, dtype: torch.dtype) -> tuple[int, torch.Tensor, torch.Tensor]:
        """(the draw it was made at, each slot's counter then, the values of each slot's next draws of n elements
        ``[S, size, n]``, converted to ``kind`` in ``dtype``).

        The e-th element of slot s's c-th draw is splitmix64(splitmix64(key_s + c·γ) + (e + 1)·γ): a function of
        (key, c, e) alone, so the values of several upcoming draws are computed at once, in one pass of a few
        kernels (a draw is small: the kernels' overhead, not their arithmetic, is its cost), and then looked up one
        draw at a time. A block stays valid while fewer than ``size`` draws have been taken since it was made, since
        no counter can have passed its end."""
        made, base, values = self._blocks.get((n, kind, dtype), (-1, None, None))
        if values is None or self._draws - made >= values.shape[1]:
            size = max(1, min(64, 65536 // (len(self.slots) * n)))
            base = self._counters.clone()
            counters = base.unsqueeze(1) + torch.arange(size, dtype=torch.int64)             # [S, size]
            keys = _mix(self._keys.unsqueeze(1) + counters * _signed(_GOLDEN))            # one per (slot, draw)
            index = torch.arange(1, n + 1, dtype=torch.int64) * _signed(_GOLDEN)
            bits = _mix(keys.unsqueeze(2) + index)                                         # [S, size, n]
            if kind == "uniform" and dtype != torch.float64:        # 24 bits: exact in float32
                values = _shr(bits, 40).to(torch.float32).mul_(2.0**-24).to(dtype)
            else:                                                   # 53 bits, in (0, 1) for Φ⁻¹
                u = _shr(bits, 11).to(torch.float64)
                values = u.mul_(2.0**-53) if kind == "uniform" else torch.special.ndtri(
                    u.add_(0.5).mul_(2.0**-53)).to(dtype)
            made = self._draws
            self._blocks[(n, kind, dtype)] = (made, base, values)
        return made, base, values

    def _draw(self, kind: str, shape: Iterable[int], dtype: torch.dtype, device,
              rows: torch.Tensor | None) -> torch.Tensor:
        """One draw ``[num_slots, *shape]``; advances the counters of ``rows`` (default: all)."""
        shape = tuple(int(s) for s in shape)
        made, base, values = self._block(math.prod(shape), kind, dtype)
        if self._aligned:
            out = values[:, self._draws - made].clone()         # a copy: callers may scale it in place
        else:
            out = values[self._rows, self._counters - base]
        self._draws += 1
        if rows is None:
            self._counters += 1
        else:
            rows = rows.reshape(len(self.slots)).to(device="cpu", dtype=torch.bool)
            self._counters += rows
            self._aligned = self._aligned and bool(rows.all())
        out = out.view(len(self.slots), *shape)
        return out if device is None else out.to(device)

    def uniform(self, shape: Iterable[int], dtype: torch.dtype = torch.float32, device=None,
                rows: torch.Tensor | None = None) -> torch.Tensor:
        """U[0, 1) draws ``[num_slots, *shape]`` (24 random bits for float32 and below, 53 for float64).

        ``rows`` (bool ``[num_slots]``): the slots that take part in this draw; only their counters advance (the
        other rows' values are returned too, but are not theirs to use)."""
        return self._draw("uniform", shape, dtype, device, rows)

    def normal(self, shape: Iterable[int], dtype: torch.dtype = torch.float32, device=None,
               rows: torch.Tensor | None = None) -> torch.Tensor:
        """N(0, 1) draws ``[num_slots, *shape]``: Φ⁻¹(u) of 53-bit uniforms u in (0, 1), in ``dtype``."""
        return self._draw("normal", shape, dtype, device, rows)

    def integers(self, low: int, high: int, shape: Iterable[int], device=None,
                 rows: torch.Tensor | None = None) -> torch.Tensor:
        """Integers uniform in [low, high), int64 ``[num_slots, *shape]``."""
        if not high > low:
            raise ValueError(f"integers(low, high) needs high > low; got {low}, {high}.")
        u = self.uniform(shape, torch.float64, device, rows)
        return (low + (u * (high - low)).floor().to(torch.int64)).clamp_max_(high - 1)

    def check_shape(self, shape: Sequence[int], what: str) -> None:
        """Refuse a draw whose leading dim is not the task dim: the streams hand out one row per task slot."""
        if len(shape) == 0 or shape[0] != self.num_slots:
            raise ValueError(f"{what} of shape {tuple(shape)} was drawn while the task streams of "
                             f"{self.num_slots} task slots are active; a draw there must lead with the task dim "
                             f"({self.num_slots}, ...). Draw with sample_shape=() inside the sampler.")


_ACTIVE: contextvars.ContextVar[TaskStreams | None] = contextvars.ContextVar("memrl_trl_task_streams", default=None)


def current() -> TaskStreams | None:
    """The task streams active in this context (:func:`active`), or ``None``: draw from torch's generators."""
    return _ACTIVE.get()


@contextlib.contextmanager
def active(streams: TaskStreams | None) -> Iterator[TaskStreams | None]:
    """Make ``streams`` the ones :func:`current` returns inside the block (``None``: torch's generators)."""
    token = _ACTIVE.set(streams)
    try:
        yield streams
    finally:
        _ACTIVE.reset(token)


@contextlib.contextmanager
def isolated_stream(seed: int, generators: list[torch.Generator]):
    """Run a block on its own random stream: torch's global generators (CPU, and CUDA when in use) and the
    given env generators are seeded from ``seed`` and restored afterwards."""
    devices = list(range(torch.cuda.device_count())) if torch.cuda.is_initialized() else []
    saved = [g.get_state() for g in generators]
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(seed)
        for i, g in enumerate(generators):
            g.manual_seed(seed + 7919 * (i + 1))
        try:
            yield
        finally:
            for g, state in zip(generators, saved):
                g.set_state(state)


def draw_seed(seed: int, iteration: int, draw: int) -> int:
    """The seed of an extra evaluation draw, a function of (run seed, iteration, draw) only."""
    return (int(seed) * 1_000_003 + int(iteration) * 9_973 + int(draw)) % (2**62)
