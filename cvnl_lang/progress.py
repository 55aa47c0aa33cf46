"""Progress on a terminal and in a log: section and phase headers, what is running with counts and
an ETA, and a heartbeat, so that a long run is never silent for long.

The commands open a ``session()`` (``cvnlc run``, ``cvnlc train``); the code doing the work reports to
``current()``, which is a silent reporter when no session is open (library calls and tests stay
quiet). What a reporter prints goes to stderr and is output only: nothing here reads or changes a
result.

* ``section(title)`` / ``phase(title)``: a header line ("══ round 1 of 2 ══", "── Step 1 ... ──").
* ``line(text)``: a lasting line (a job started, a round's result).
* ``activity(text)``: a ``with`` block for something that is running (a chain, a batch of queries,
  the training jobs); ``update(text, eta_s)`` says how far it is. The heartbeat prints it.
* The heartbeat: when nothing has been printed for three quarters of ``interval`` seconds it prints
  the elapsed time, the phase and the activities, so a log has a line at least every ``interval``
  seconds. ``interval`` defaults to ``CVNL_PROGRESS_INTERVAL`` (seconds; 0 or "off": no heartbeat),
  else 30 s.

Every line is a plain line, on a terminal too: no carriage-return redraws, which the commands'
other output (printed to stdout as they go) would run into. On a terminal the live views are
rich's: the training bars (while they show, the heartbeat waits) and the verifier's status line,
above which these lines print.
"""
from __future__ import annotations

import contextlib
import itertools
import os
import sys
import threading
import time
from typing import Callable, TextIO

INTERVAL_ENV = "CVNL_PROGRESS_INTERVAL"
DEFAULT_INTERVAL_S = 30.0
# the heartbeat speaks once this fraction of the interval has passed in silence, and looks this
# often (a fraction of the interval, at most a second): the longest silence stays below the interval
SPEAK_AFTER = 0.75
LOOK_EVERY = 0.05
MAX_ACTIVITIES_SHOWN = 3

# One lock for every reporter's state and writes. A fork waits for it (os.register_at_fork), so a
# worker process is never forked while the heartbeat thread is half way through a write to stderr
# (the child would inherit stderr's buffer locked).
_LOCK = threading.RLock()
if hasattr(os, "register_at_fork"):
    os.register_at_fork(before=_LOCK.acquire, after_in_parent=_LOCK.release, after_in_child=_LOCK.release)


def interval_from_env(default: float = DEFAULT_INTERVAL_S) -> float | None:
    """The heartbeat interval in seconds from ``CVNL_PROGRESS_INTERVAL``: None for 0 or "off" (no
    heartbeat); the default when it is unset or not a number."""
    raw = os.environ.get(INTERVAL_ENV, "").strip().lower()
    if not raw:
        return default
    if raw in ("0", "off", "none", "no"):
        return None
    try:
        value = float(raw)
    except ValueError:
        return default
    return value if value > 0 else None


def duration(seconds: float) -> str:
    """12.3s, 4m05s, 1h02m: short and of roughly constant width."""
    seconds = max(0.0, float(seconds))
    if seconds < 60:
        return f"{seconds:.1f}s"
    minutes, secs = divmod(int(round(seconds)), 60)
    if minutes < 60:
        return f"{minutes}m{secs:02d}s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m"


def eta_from_rate(done: float, total: float, elapsed_s: float) -> float | None:
    """Seconds left if the rest goes as fast as what is done; None before anything is done."""
    if done >= total > 0:
        return 0.0
    if done <= 0 or elapsed_s <= 0:
        return None
    return elapsed_s * (total - done) / done


class Activity:
    """Something running: its text, when it started and, once known, the seconds it has left."""

    def __init__(self, reporter: "Reporter", text: str):
        self.reporter = reporter
        self.text = text
        self.started = reporter.clock()
        self._eta: tuple[float, float] | None = None   # (seconds left, when that was said)

    def update(self, text: str | None = None, eta_s: float | None = None) -> None:
        if text is not None:
            self.text = text
        self._eta = None if eta_s is None else (float(eta_s), self.reporter.clock())

    def render(self, now: float) -> str:
        out = f"{self.text} ({duration(now - self.started)}"
        if self._eta is not None:
            left, said = self._eta
            out += f", ETA ~{duration(max(0.0, left - (now - said)))}"
        return out + ")"


class Reporter:
    """Prints progress to ``stream`` (default: sys.stderr at the time of each write, so that rich's
    live displays and test captures see it)."""

    enabled = True

    def __init__(self, stream: TextIO | None = None, interval: float | None = DEFAULT_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic):
        self._stream = stream
        self.interval = interval
        self.clock = clock
        self.t0 = clock()
        self.last_line = self.t0
        self.phase_name: str | None = None
        self.phase_started = self.t0
        self._counters: dict[str, int] = {}
        self._activities: dict[int, Activity] = {}
        self._ids = itertools.count()
        self._lock = _LOCK
        self._live_displays = 0      # rich bars show the progress on the terminal: no heartbeat
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def stream(self) -> TextIO:
        return self._stream if self._stream is not None else sys.stderr

    def _write(self, text: str) -> None:
        with self._lock:
            if self._stream is None:
                with contextlib.suppress(Exception):  # keep stdout's lines before ours in a shared log
                    sys.stdout.flush()
            try:
                self.stream.write(text + "\n")
                self.stream.flush()
            except (OSError, ValueError):  # a closed pipe: progress is not worth failing for
                return
            self.last_line = self.clock()

    def _stamp(self, now: float | None = None) -> str:
        now = self.clock() if now is None else now
        return f"[{duration(now - self.t0):>7}]"

    # ---- what callers say ---------------------------------------------------------------------

    def line(self, text: str) -> None:
        self._write(f"{self._stamp()} {text}")

    def section(self, title: str) -> None:
        """A header above phases (a round of ``cvnlc run``)."""
        self._write(f"{self._stamp()} ══ {title} ══")

    def phase(self, title: str) -> None:
        """A header for a step; counters (``count``) start again."""
        self.enter(title)
        self._write(f"{self._stamp()} ── {title} ──")

    def enter(self, title: str) -> None:
        """What the heartbeat names as the phase from now on, without a header (the setting up
        between two steps' headers)."""
        with self._lock:
            self.phase_name, self.phase_started = title, self.clock()
            self._counters.clear()

    def count(self, key: str) -> int:
        """1, 2, 3 ... for each call with ``key`` in the current phase (chain attempts, batches)."""
        with self._lock:
            self._counters[key] = self._counters.get(key, 0) + 1
            return self._counters[key]

    @contextlib.contextmanager
    def activity(self, text: str):
        act = Activity(self, text)
        key = next(self._ids)
        with self._lock:
            self._activities[key] = act
        try:
            yield act
        finally:
            with self._lock:
                self._activities.pop(key, None)

    @contextlib.contextmanager
    def live_display(self):
        """While rich bars show the progress on the terminal: no heartbeat lines of ours."""
        with self._lock:
            self._live_displays += 1
        try:
            yield
        finally:
            with self._lock:
                self._live_displays -= 1

    def status(self, now: float | None = None) -> str:
        """The elapsed time, the phase and what is running."""
        now = self.clock() if now is None else now
        with self._lock:
            acts = sorted(self._activities.values(), key=lambda a: a.started)
            phase = self.phase_name
            since = now - self.phase_started
            parts = [a.render(now) for a in acts[:MAX_ACTIVITIES_SHOWN]]
        if len(acts) > MAX_ACTIVITIES_SHOWN:
            parts.append(f"and {len(acts) - MAX_ACTIVITIES_SHOWN} more")
        where = f"{phase} ({duration(since)} in)" if phase else "working"
        return f"{self._stamp(now)} … {where}: " + (" › ".join(parts) if parts else "no verifier call or job running")

    # ---- the heartbeat ------------------------------------------------------------------------

    def start(self) -> None:
        if self.interval is None or self._thread is not None:
            return
        self._thread = threading.Thread(target=self._beat, name="cvnl-progress", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def _beat(self) -> None:
        look = min(1.0, self.interval * LOOK_EVERY)
        while not self._stop.wait(look):
            now = self.clock()
            if not self._live_displays and now - self.last_line >= SPEAK_AFTER * self.interval:
                self._write(self.status(now))


class SilentReporter(Reporter):
    """What ``current()`` gives outside a session: every call accepted, nothing printed."""

    enabled = False

    def __init__(self):
        super().__init__(interval=None)

    def _write(self, text: str) -> None:
        return


_SILENT = SilentReporter()
_active: Reporter | None = None


def current() -> Reporter:
    """The open session's reporter, else a silent one."""
    return _active if _active is not None else _SILENT


@contextlib.contextmanager
def session(enabled: bool = True, interval: float | None | str = "env", stream: TextIO | None = None):
    """Open progress reporting for a command (``interval="env"``: from CVNL_PROGRESS_INTERVAL).
    Inside an open session another one is the same reporter (``cvnlc run`` trains inside its own);
    ``enabled=False`` opens a silent one (a quiet flag), which inner sessions keep silent too."""
    global _active
    with _LOCK:
        outer = _active
        if outer is None:
            every = interval_from_env() if interval == "env" else interval
            _active = Reporter(stream, every) if enabled else SilentReporter()
    if outer is not None:
        yield outer
        return
    reporter = _active
    reporter.start()
    try:
        yield reporter
    finally:
        reporter.stop()
        with _LOCK:
            _active = None
