"""Child processes that do not outlive their parent, whatever signal ended it (kill -9 included).

A worker blocked on its task queue never notices that the parent is gone: it would live on as an
orphan holding its memory. Two guards end it:

- Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, so the kernel kills the child at once. The kernel
  fires it when the *thread* that forked the child exits, not the process, so it is only armed
  when the child was forked from the main thread (the pipeline's worker threads come and go).
- Everywhere: a daemon thread that polls ``os.getppid()`` and exits when the child has been
  re-parented (``getppid`` names the parent process, so a thread ending never trips it).

``watch_parent`` is for forked workers (a process pool's initializer). ``die_with_parent_preexec``
is a ``preexec_fn`` for ``subprocess.Popen``: only the prctl guard survives ``exec``.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time

POLL_INTERVAL_S = 0.5
PR_SET_PDEATHSIG = 1


def _load_prctl():
    """libc's prctl, looked up once in the parent: a child between fork and exec should do as
    little as possible (no imports, no dlopen)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _load_prctl()


def forked_from_main_thread() -> bool:
    """True in the parent when a child forked now would get its death signal from the whole process."""
    return threading.current_thread() is threading.main_thread()


def _arm_death_signal() -> bool:
    if _PRCTL is None:
        return False
    return _PRCTL(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0


def _poll_parent(parent_pid: int) -> None:
    while True:
        if os.getppid() != parent_pid:
            os._exit(1)  # the parent is gone: nothing to report to, nothing to clean up
        time.sleep(POLL_INTERVAL_S)


def watch_parent(parent_pid: int, death_signal: bool = True) -> None:
    """In a freshly forked worker: exit as soon as ``parent_pid`` is no longer this process's parent.

    ``death_signal``: also arm PR_SET_PDEATHSIG (pass ``forked_from_main_thread()`` as seen by the
    parent). Interrupts are the parent's to handle: a Ctrl-C reaches the whole process group, and a
    worker would otherwise print a traceback of its own; a forked worker also inherits the parent's
    Python-level SIGTERM handler, which is meant for the parent alone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if death_signal:
        _arm_death_signal()
    if os.getppid() != parent_pid:  # the parent died before the guards were up
        os._exit(1)
    threading.Thread(target=_poll_parent, args=(parent_pid,), name="cvnl-parent-watch", daemon=True).start()


def die_with_parent_preexec(parent_pid: int):
    """A ``preexec_fn`` for ``subprocess.Popen``: the child gets SIGKILL when the parent thread that
    starts it exits (on Linux; elsewhere it does nothing). Start such children from a thread that
    waits for them."""
    def arm() -> None:
        _arm_death_signal()
        if os.getppid() != parent_pid:
            os._exit(1)
    return arm
