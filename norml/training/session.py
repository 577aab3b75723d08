"""A training's SIGTERM/SIGINT stop request (its run directories are held by norml.run_dir.RunDir)."""

from __future__ import annotations

import signal
import threading


class StopRequest:
    """SIGTERM and SIGINT handlers for the `with` block (installed from the main thread only).

    The first signal only records itself (`signum`), for the loop to stop after its chunk; it
    also puts back the handlers there were before, so that a second one aborts at once as it
    would have without norml: SIGTERM's default ends the process, Ctrl-C raises KeyboardInterrupt
    (the last checkpoint written stays current). A signal ignored before (SIG_IGN) stays ignored.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self, active: bool = True):
        self.signum: int | None = None
        self._active = active and threading.current_thread() is threading.main_thread()
        self._previous: dict[int, object] = {}

    def __enter__(self) -> StopRequest:
        if self._active:
            for signum in self.SIGNALS:
                previous = signal.getsignal(signum)
                if previous is not signal.SIG_IGN:
                    self._previous[signum] = previous
                    signal.signal(signum, self._handle)
        return self

    def _handle(self, signum: int, frame) -> None:
        self.signum = signum
        self._restore()

    def _restore(self) -> None:
        previous, self._previous = self._previous, {}
        for signum, handler in previous.items():  # None: a handler not set from Python, so the default
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)  # type: ignore[arg-type]

    def __exit__(self, *exc) -> None:
        self._restore()
