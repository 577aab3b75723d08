"""A training's hold on its run directories: their locks and the SIGTERM/SIGINT stop request."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from pathlib import Path

from norml import run_dir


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


@contextlib.contextmanager
def session(outs: list[Path | None], force: bool, resume: bool, lock: bool = True) -> Iterator[StopRequest]:
    """The run directories' locks and the stop request, held for a training's duration.

    A new run's directory is checked (`run_dir.prepare`) before it is locked. `lock=False`
    (a process of a multi-process run other than the writer) touches no directory.
    """
    with contextlib.ExitStack() as stack:
        for out in outs:
            if out is not None and lock:
                if not resume:
                    run_dir.prepare(out, force)
                stack.enter_context(run_dir.locked(out, create=not resume))
        yield stack.enter_context(StopRequest(active=any(o is not None for o in outs)))
