"""Process pools whose workers never outlive the command that started them.

``guarded_pool`` gives every worker the parent-death guards of ``parent_watch`` (kill -9 of the
command included); ``killed_on_interrupt`` kills a pool's workers at once when the command gets
SIGTERM or SIGINT (``cvnl_lang.interrupt``), so it is not kept waiting for the work in flight.
Use them together::

    with killed_on_interrupt(guarded_pool(jobs)) as pool:
        results = list(pool.map(fn, items))
"""
from __future__ import annotations

import contextlib
import os
from concurrent.futures import ProcessPoolExecutor

from cvnl_lang import interrupt
from cvnl_lang.parent_watch import forked_from_main_thread, watch_parent


def guarded_pool(jobs: int, mp_context=None) -> ProcessPoolExecutor:
    """A ProcessPoolExecutor whose workers exit when this process ends, however it ends. Create it
    (and, with fork, submit its first task) from the main thread to have the kernel's guard too."""
    return ProcessPoolExecutor(max_workers=jobs, mp_context=mp_context, initializer=watch_parent,
                               initargs=(os.getpid(), forked_from_main_thread()))


def kill_workers(pool: ProcessPoolExecutor) -> None:
    """SIGKILL every worker of ``pool``: the pool turns broken and its waiting callers get
    BrokenProcessPool at once. (Python 3.11 has no public call for this; 3.14 adds kill_workers.)"""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        proc.kill()


def kill_on_interrupt(pool: ProcessPoolExecutor):
    """Register ``pool`` to be killed on SIGTERM/SIGINT; returns the token for ``interrupt.forget``."""
    return interrupt.stop_on_interrupt(lambda: kill_workers(pool))


@contextlib.contextmanager
def killed_on_interrupt(pool: ProcessPoolExecutor):
    """``with``: the pool itself, shut down on exit, its workers killed if the command is interrupted."""
    token = kill_on_interrupt(pool)
    try:
        with pool:
            yield pool
    finally:
        interrupt.forget(token)
