"""SIGTERM and SIGINT end a command cleanly: child processes stop at once, the command unwinds.

``timeout``, batch schedulers and CI stop a job with SIGTERM, whose default action kills the
process on the spot: no message, and the worker processes left behind. While ``handle_interrupts``
is active, SIGTERM and SIGINT both

1. stop every registered child process at once (``stop_on_interrupt``): a worker mid-obligation
   could otherwise keep the command waiting for up to its time limit, and
2. raise ``Interrupted`` in the main thread, so ``finally`` blocks and context managers run
   (temporary files removed, pools shut down) and the command line prints how to resume.

A second signal, or unwinding out of the block that takes longer than ``UNWIND_LIMIT_S``, ends the
process with ``os._exit`` and the same exit code. Files are written atomically
(``cvnl_lang.fsutil``), so either way none is left half written.
"""
from __future__ import annotations

import contextlib
import itertools
import os
import signal
import sys
import threading

UNWIND_LIMIT_S = 5.0
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """The command was stopped by a signal. A KeyboardInterrupt, so code that already treats Ctrl-C
    as "stop now" (and not as an error to report) treats SIGTERM the same way."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(signal.Signals(self.signum).name)

    @property
    def exit_code(self) -> int:
        """The shell's convention for death by signal: 130 for SIGINT, 143 for SIGTERM."""
        return 128 + self.signum


# id -> a callable that stops one child (or pool of children) at once. Plain dict operations are
# atomic under the GIL, so the signal handler, which runs in the main thread between any two
# bytecodes, never waits on a lock the interrupted code might hold.
_stoppers: dict[int, object] = {}
_ids = itertools.count()
_interrupted: list[int] = []   # the signal received, once one is
_watchdogs: list[threading.Timer] = []


def is_interrupted() -> int:
    """The signal that interrupted the command (0 while it runs on): work not yet started skips."""
    return _interrupted[0] if _interrupted else 0


def stop_on_interrupt(stop) -> object:
    """Register ``stop()`` (kill or terminate a child process or pool) to run on SIGTERM/SIGINT.
    Returns a token for ``forget``."""
    token = next(_ids)
    _stoppers[token] = stop
    return token


def forget(token) -> None:
    _stoppers.pop(token, None)


def stop_children() -> None:
    for stop in list(_stoppers.values()):
        try:
            stop()
        except Exception:  # noqa: BLE001 - a child that is already gone needs no stopping
            pass


def _exit_now(signum: int, why: str) -> None:
    stop_children()
    print(f"interrupted ({signal.Signals(signum).name}): {why}", file=sys.stderr, flush=True)
    os._exit(128 + signum)


def _on_signal(signum, _frame) -> None:
    if _interrupted:  # a second signal while unwinding: the user means it
        _exit_now(signum, "stopped at once")
    _interrupted.append(signum)
    stop_children()
    watchdog = threading.Timer(UNWIND_LIMIT_S, _exit_now, args=(signum, "the clean-up took too long"))
    watchdog.daemon = True
    watchdog.start()
    _watchdogs.append(watchdog)
    raise Interrupted(signum)


@contextlib.contextmanager
def handle_interrupts():
    """Within the block, SIGTERM/SIGINT stop the registered children and raise ``Interrupted``.
    Does nothing off the main thread (Python delivers signals to the main thread only); the
    previous handlers come back afterwards (``cvnl_lang.cli.main`` also runs inside tests)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    _interrupted.clear()
    for s in SIGNALS:
        signal.signal(s, _on_signal)
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        # unwound in time: the command line reports the interruption (or a test goes on)
        while _watchdogs:
            _watchdogs.pop().cancel()
