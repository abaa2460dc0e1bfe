"""Interrupts that never land inside a computation: SIGINT and SIGTERM handlers that only record the signal.

A ``KeyboardInterrupt`` raised by Python's default handler lands wherever the main thread is, e.g. inside a
``params.to_module(...)`` block, whose exit turns it into an unrelated ``RuntimeError``. The trainer installs
:class:`Signals` instead and calls :meth:`Signals.check` between the pieces of an iteration; the loop then saves the
last complete iteration and raises :class:`RunInterrupted`.
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path

__all__ = ["RunInterrupted", "SignalStop", "Signals"]


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by SIGINT or SIGTERM after saving its last complete iteration (a ``KeyboardInterrupt``).

    Attributes:
        signum: the signal received.
        iteration: the iteration saved in the checkpoint, or None when none was complete yet.
        exit_code: 128 + ``signum`` (130 for SIGINT, 143 for SIGTERM), what ``train.py`` exits with.
    """

    def __init__(self, signum: int, iteration: int | None, path: Path):
        self.signum, self.iteration, self.path = int(signum), iteration, path
        self.exit_code = 128 + self.signum
        saved = (f"saved iteration {iteration} to {path}; run again with the same run dir to resume"
                 if iteration is not None else "no iteration was complete, nothing was saved")
        super().__init__(f"{signal.Signals(self.signum).name} received: {saved}")

    def __reduce__(self):           # picklable with its fields, e.g. back from a process-pool worker
        return type(self), (self.signum, self.iteration, self.path)


class SignalStop(BaseException):
    """Raised by the loop itself, between computations, when a signal has arrived."""


class Signals:
    """SIGINT and SIGTERM handlers that only record the signal, as a context manager (main thread only).

    Raising from a handler would land anywhere, e.g. inside a ``params.to_module(...)`` block, whose exit turns
    the ``KeyboardInterrupt`` into an unrelated ``RuntimeError``; the loop reads the flag instead (``check``).
    A second signal raises ``KeyboardInterrupt`` at once, except while the last iteration is being saved.
    The previous handlers are restored on exit.
    """

    def __init__(self):
        self.received: list[int] = []
        self.saving = False
        self._previous: dict[int, object] = {}

    def __enter__(self) -> Signals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        self.received.append(signum)
        if len(self.received) > 1 and not self.saving:
            raise KeyboardInterrupt

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)

    @property
    def signum(self) -> int | None:
        return self.received[0] if self.received else None

    def check(self) -> None:
        if self.received:
            raise SignalStop
