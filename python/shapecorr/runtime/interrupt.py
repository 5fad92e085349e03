"""Stop a long run at its next checkpoint when asked to by a signal.

A training epoch on FAUST takes minutes on a CPU, and a kill in the middle of one loses it.
:class:`StopAtCheckpoint` turns the first SIGINT (Ctrl-C) or SIGTERM (what a batch scheduler
such as SLURM sends before it kills a job) into a request that the run checks at its next
checkpoint, so it stops there with nothing lost; ``--resume`` then continues exactly. The
handlers are put back as they were on the first signal, so a second one stops the process at
once, as it would have without this class.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopAtCheckpoint:
    """Context manager: inside it, the first SIGINT or SIGTERM sets :attr:`signum` instead of
    stopping the process, and ``log`` says so. Calling the object asks whether a stop was
    requested. A signal already ignored stays ignored. Outside the main thread, where Python
    cannot install handlers, it does nothing and never requests a stop."""

    def __init__(self, log: Callable[[str], None], what: str = "the epoch"):
        self.log = log
        self.what = what
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    def __call__(self) -> bool:
        return self.signum is not None

    @property
    def exit_code(self) -> int:
        """The shell's code for death by the signal received (130 for SIGINT, 143 for
        SIGTERM), so a script or scheduler sees that the run did not finish."""
        return 128 + int(self.signum or 0)

    def _handle(self, signum: int, frame) -> None:
        self.signum = signum
        self._restore()  # a second signal acts as it would have without us
        self.log(
            f"{signal.Signals(signum).name}: finishing {self.what} and stopping at its "
            "checkpoint; send it again to stop at once"
        )

    def _restore(self) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous = {}

    def __enter__(self) -> StopAtCheckpoint:
        if threading.current_thread() is threading.main_thread():
            for s in SIGNALS:
                # A signal the process ignores (SIGINT in a background job) stays ignored.
                if signal.getsignal(s) is not signal.SIG_IGN:
                    self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        self._restore()
