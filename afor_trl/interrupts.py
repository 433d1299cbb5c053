"""How a training run stops on a signal: Ctrl-C (SIGINT), the SIGTERM a cluster sends before
preemption, or the SIGUSR2 Slurm sends submitit's jobs before their time limit. The first one
lets the iteration end and its checkpoint be written; the run then raises :class:`Interrupted`
(after SIGUSR2 under submitit, it hands the signal on to submitit's handler, which requeues
the job), and the same command continues it."""

from __future__ import annotations

import logging
import signal
import threading

__all__ = ["InterruptFlag", "Interrupted"]

log = logging.getLogger(__name__)


class Interrupted(KeyboardInterrupt):
    """The run stopped on a signal (Ctrl-C, or the SIGTERM a cluster sends before preemption)
    after writing the checkpoint of its last iteration."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class InterruptFlag:
    """From construction to :meth:`restore`, the first Ctrl-C (SIGINT) or SIGTERM (what Slurm
    sends before preemption or at the time limit) only sets :attr:`requested`, so that the loop
    can end its iteration and save a consistent checkpoint; a second one of the same signal
    acts at once. (A KeyboardInterrupt raised inside TorchRL's functional calls can surface as
    another exception and leave the modules half swapped.) Outside the main thread, where
    signals cannot be caught, it does nothing."""

    # SIGUSR2 (not on Windows): submitit's timeout and preemption signal.
    SIGNALS = tuple(
        getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGUSR2") if hasattr(signal, name)
    )

    def __init__(self) -> None:
        self.requested = False
        self.signum: int | None = None
        self._previous: dict[int, object] = {}
        if threading.current_thread() is threading.main_thread():
            for signum in self.SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)

    def _handle(self, signum: int, frame: object) -> None:
        self.requested, self.signum = True, signum
        signal.signal(signum, self._previous[signum])
        name = signal.Signals(signum).name
        log.warning(
            "%s: stopping after this iteration, with a checkpoint; %s again stops at once, unsaved",
            name,
            name,
        )

    def hand_over(self) -> None:
        """Once the checkpoint is written: a caught SIGUSR2 goes on to the Python handler it
        displaced (submitit's, which requeues the job and exits); nothing otherwise."""
        usr2 = getattr(signal, "SIGUSR2", None)
        previous = self._previous.get(usr2)
        if usr2 is not None and self.signum == usr2 and callable(previous):
            self.restore()
            signal.raise_signal(usr2)

    def restore(self) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous = {}
