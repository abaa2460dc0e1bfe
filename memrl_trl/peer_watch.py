"""The heartbeat of a ``torch.distributed`` job's processes (:class:`PeerWatch`), kept in the job's c10d store.

Each process beats every :data:`BEAT_S` seconds and records why it stops, so that the others can wait for rank 0
outside any collective (its evaluations take as long as they take), tell a process that went silent (SIGKILL,
SIGSTOP, a dead node) from one that was interrupted, and, under torchrun, notice that the agent that started them
died. :mod:`memrl_trl.distributed` starts one per process of a group of its own; its module docstring says how the
trainer uses it.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time

__all__ = ["BEAT_S", "PeerWatch", "ProcessGroupLost"]

log = logging.getLogger(__name__)

#: how often each process's :class:`PeerWatch` beats (and checks its parent), in seconds
BEAT_S = 1.0


class ProcessGroupLost(RuntimeError):
    """A collective failed: another process of the job died or was stopped (its own log says why)."""


class PeerWatch:
    """Heartbeats and stop records of the processes of a job, in its c10d store (under ``memrl/<n>/``).

    A daemon thread sets ``beat/<rank>`` every :data:`BEAT_S` seconds; a process that stops records why
    (:meth:`record`: ``interrupted``, ``lost``, or the error's class, e.g. ``NonFiniteError``); a process killed by
    SIGKILL, or stopped by SIGSTOP, only stops beating. With ``watch_parent`` (torchrun's workers), the thread also
    sends this process SIGTERM once its parent, the agent, is gone.

    Args:
        store: the job's store (every process passes the same one, with the same prefix).
        rank: this process's rank.
        world_size: the number of processes.
        timeout_s: how long another process may be silent before it counts as lost.
        watch_parent: stop this process (SIGTERM) when its parent process dies.
    """

    def __init__(self, store, rank: int, world_size: int, timeout_s: float, watch_parent: bool = False):
        self.store, self.rank, self.world_size, self.timeout_s = store, rank, world_size, float(timeout_s)
        self.parent = os.getppid() if watch_parent else None
        self.agent_lost = False
        self._beats = 0
        self._stop = threading.Event()
        self._beat()
        self._thread = threading.Thread(target=self._run, name="memrl-peer-watch", daemon=True)
        self._thread.start()

    def _beat(self) -> None:
        try:
            self.store.set(f"beat/{self.rank}", str(self._beats))
            self._beats += 1
        except Exception:       # the store's host is gone (the agent, or rank 0): the others notice
            pass

    def _run(self) -> None:
        while not self._stop.wait(BEAT_S):
            if self.parent is not None and os.getppid() != self.parent:
                log.error("the torchrun agent (pid %d) that started process %d is gone: this process stops, as "
                          "if by SIGTERM", self.parent, self.rank)
                self.parent, self.agent_lost = None, True
                os.kill(os.getpid(), signal.SIGTERM)
            if not self.agent_lost:         # the agent hosted the store: no one to beat for
                self._beat()

    def close(self) -> None:
        """Stop the thread (the records stay in the store)."""
        self._stop.set()
        self._thread.join(timeout=2 * BEAT_S)

    def record(self, outcome: str) -> None:
        """Record why this process stops, for the others to read (:meth:`lost_peer`, :meth:`wait_for`)."""
        if self.agent_lost:
            return
        try:
            self.store.set(f"stop/{self.rank}", outcome)
        except Exception:       # the store is gone: nothing to tell
            pass

    def _get(self, key: str) -> str | None:
        return self.store.get(key).decode() if self.store.check([key]) else None

    def lost_peer(self, grace: float = 3 * BEAT_S) -> str | None:
        """Which part of the job is gone, as words (``"process 1"``, ``"the torchrun agent"``), or None when every
        other process still beats or stopped on a signal of its own, within ``grace`` seconds.

        Asked after a SIGTERM: torchrun sends it to the remaining processes once one has failed, as it does to all
        of them when the job itself is stopped; a process that neither beats nor recorded an interrupt tells the
        first case from the second. An unreachable store counts as lost (its host is the agent or rank 0).
        """
        if self.agent_lost:
            return "the torchrun agent"
        peers = [r for r in range(self.world_size) if r != self.rank]
        try:
            first = {r: self._get(f"beat/{r}") for r in peers}
            deadline = time.monotonic() + grace
            while True:
                for r in list(peers):
                    outcome = self._get(f"stop/{r}")
                    if outcome == "interrupted" or (outcome is None and self._get(f"beat/{r}") != first[r]):
                        peers.remove(r)            # interrupted too, or alive
                    elif outcome is not None:
                        return f"process {r} (it stopped: {outcome})"
                if not peers:
                    return None
                if time.monotonic() > deadline:
                    return f"process {peers[0]} (silent for {grace:.0f} s)"
                time.sleep(0.1)
        except Exception as err:
            return f"the job's store, whose host (the torchrun agent or rank 0) is gone ({err})"

    def post(self, key: str) -> None:
        """Set ``key`` for :meth:`wait_for`."""
        self.store.set(f"note/{key}", "1")

    def wait_for(self, key: str, source: int = 0, check=None) -> None:
        """Wait until process ``source`` posts ``key``, calling ``check()`` (e.g. a signal check) meanwhile; raise
        :class:`ProcessGroupLost` when it stops first or is silent for ``timeout_s``."""
        last, since = None, time.monotonic()
        while True:
            if check is not None:
                check()
            try:
                if self.store.check([f"note/{key}"]):
                    return
                outcome, beat = self._get(f"stop/{source}"), self._get(f"beat/{source}")
            except Exception as err:
                raise ProcessGroupLost(f"process {self.rank} of {self.world_size} lost the job's store ({err}). "
                                       f"Another process stopped; its own log says why.") from err
            if outcome is not None:
                raise ProcessGroupLost(f"process {self.rank} of {self.world_size}: process {source} stopped "
                                       f"({outcome}); its own log says why.")
            if beat != last:
                last, since = beat, time.monotonic()
            elif time.monotonic() - since > self.timeout_s:
                raise ProcessGroupLost(f"process {self.rank} of {self.world_size}: process {source} has been silent "
                                       f"for {self.timeout_s:g} s (dist_timeout); stopped or hung.")
            time.sleep(0.05)
