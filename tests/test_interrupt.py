"""Interrupted runs: SIGTERM / SIGINT / kill -9 of `cvnlc verify` leave no worker behind, the
command says how to resume and exits 143 / 130, and a rerun reuses the answers already decided.

The signals are real: `cvnlc verify` runs as a subprocess in a session of its own, so every process
it starts (workers re-parented to init included) is found by its session id in /proc."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from cvnl_lang.generate import vdp_network

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc")

CVNLC = [sys.executable, "-c", "import sys; from cvnl_lang.cli import main; sys.exit(main())"]
WORKERS_WAIT_S = 60.0   # imports, model load and derivation before the pool is forked (a busy machine)


def _stat(pid: int) -> list[str] | None:
    """Fields of /proc/PID/stat after the command name: [state, ppid, pgrp, session, ...]."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text.rsplit(")", 1)[1].split()


def _live_in_session(sid: int) -> list[int]:
    """Processes of session ``sid`` that still run (a zombie has ended; init reaps it when it will)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            st = _stat(int(entry))
            if st is not None and int(st[3]) == sid and st[0] != "Z":
                out.append(int(entry))
    return out


def _children(pid: int) -> list[int]:
    """The live direct children of ``pid``, the session leader."""
    return [p for p in _live_in_session(pid) if p != pid and int((_stat(p) or [0, 0])[1]) == pid]


def _wait_for(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def _cache_files(out: Path) -> list[Path]:
    return sorted((out / "cache").glob("*.json")) if (out / "cache").is_dir() else []


def _verify_command(model: Path, out: Path) -> list[str]:
    return CVNLC + ["verify", str(model), "-o", str(out), "--no-plots", "--jobs", "2"]


def _start_verify(model: Path, out: Path) -> subprocess.Popen:
    """`cvnlc verify --jobs 2`, returned once both workers exist and some answers are cached."""
    proc = subprocess.Popen(_verify_command(model, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        _wait_for(lambda: len(_children(proc.pid)) >= 2 or proc.poll() is not None, WORKERS_WAIT_S, "the workers")
        _wait_for(lambda: _cache_files(out) or proc.poll() is not None, WORKERS_WAIT_S, "a cached answer")
    except AssertionError:
        os.killpg(proc.pid, signal.SIGKILL)
        raise
    assert proc.poll() is None, f"the run ended before it could be interrupted:\n{proc.communicate()[1]}"
    return proc


def _assert_session_ends(sid: int, within_s: float) -> None:
    try:
        _wait_for(lambda: not _live_in_session(sid), within_s, "the session's processes to end")
    except AssertionError:
        left = _live_in_session(sid)
        os.killpg(sid, signal.SIGKILL)
        raise AssertionError(f"processes left {within_s} s after the main process ended: {left}") from None


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    """Ten coupled Van der Pol oscillators with quadratic candidates: about 10 s on two cores."""
    path = tmp_path_factory.mktemp("interrupt") / "vdp10.net"
    path.write_text(vdp_network(10, seed=1))
    return path


@pytest.mark.slow
def test_sigterm_stops_workers_says_how_to_resume_and_the_rerun_reuses_the_cache(model, tmp_path):
    out = tmp_path / "out"
    proc = _start_verify(model, out)
    workers = _children(proc.pid)
    os.kill(proc.pid, signal.SIGTERM)  # the main process only, as `timeout` sends it
    t0 = time.monotonic()
    _stdout, stderr = proc.communicate(timeout=10)
    assert time.monotonic() - t0 < 5, "the main process took too long to stop"
    assert proc.returncode == 143, stderr
    assert "interrupted: the answers decided so far are kept in" in stderr
    assert "run the same command again to resume" in stderr
    assert "Traceback" not in stderr, stderr
    _assert_session_ends(proc.pid, within_s=2)
    assert all(_ended(w) for w in workers)
    assert not list(out.rglob("*.tmp")), "a half-written file was left behind"

    cached = _cache_files(out)
    assert cached, "the answers decided before the signal are in OUT/cache"
    rerun = subprocess.run(_verify_command(model, out), capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["result"] == "certified"
    # every answer the interrupted run cached is read back, not decided again
    assert report["from_cache"] >= len(cached), (report["from_cache"], len(cached))


@pytest.mark.slow
def test_kill_9_of_the_main_process_takes_the_workers_along(model, tmp_path):
    proc = _start_verify(model, tmp_path / "out")
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=10)
    _assert_session_ends(proc.pid, within_s=2)


@pytest.mark.slow
def test_ctrl_c_reaches_the_whole_group_and_exits_130_without_tracebacks(model, tmp_path):
    proc = _start_verify(model, tmp_path / "out")
    os.killpg(proc.pid, signal.SIGINT)  # a terminal sends Ctrl-C to the foreground process group
    _stdout, stderr = proc.communicate(timeout=10)
    assert proc.returncode == 130, stderr
    assert "interrupted:" in stderr and "Traceback" not in stderr, stderr
    _assert_session_ends(proc.pid, within_s=2)


# --- the guards themselves, on small stand-in processes ------------------------------------------

def _orphan_after_kill_9(parent_code: str) -> int:
    """Run ``parent_code``, whose child prints "armed PID" once its guards are up; kill -9 the
    parent; return the child's pid."""
    parent = subprocess.Popen([sys.executable, "-c", textwrap.dedent(parent_code)], stdout=subprocess.PIPE,
                              text=True, start_new_session=True)
    try:
        word, pid = parent.stdout.readline().split()
        assert word == "armed"
    finally:
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
    return int(pid)


def _ended(pid: int) -> bool:
    st = _stat(pid)
    return st is None or st[0] == "Z"


def test_a_forked_worker_polls_its_parent_where_no_death_signal_is_armed():
    child = _orphan_after_kill_9("""
        import os, time
        from cvnl_lang.parent_watch import watch_parent
        parent = os.getpid()
        if os.fork() == 0:
            watch_parent(parent, death_signal=False)   # the portable guard alone
            print("armed", os.getpid(), flush=True)
            time.sleep(60)
            os._exit(0)
        time.sleep(60)
    """)
    _wait_for(lambda: _ended(child), 2.0, "the orphaned worker to exit")


def test_a_training_subprocess_dies_with_the_thread_that_started_it():
    child = _orphan_after_kill_9("""
        import os, subprocess, sys, time
        from cvnl_lang.parent_watch import die_with_parent_preexec
        code = "import os, time; print('armed', os.getpid(), flush=True); time.sleep(60)"
        subprocess.Popen([sys.executable, "-c", code], preexec_fn=die_with_parent_preexec(os.getpid()))
        time.sleep(60)
    """)
    _wait_for(lambda: _ended(child), 2.0, "the training subprocess to exit")


def test_sigterm_terminates_running_training_scripts(monkeypatch, tmp_path):
    """`cvnlc train`/`run`: the scripts are terminated (they keep their epoch checkpoints), and the
    SIGTERM surfaces in the main thread as Interrupted with exit code 143."""
    from cvnl_lang import interrupt
    from cvnl_lang.train import runner

    script = "import time; print('{\"event\": \"data\"}', flush=True); time.sleep(60)"
    monkeypatch.setattr(runner, "_job_command", lambda *a: [sys.executable, "-c", script])
    job = SimpleNamespace(name="S1", subsystems=["S1"])
    log: list = []
    result: dict = {}

    def train():
        result["rc"] = runner._run_job(job, tmp_path, runner._Progress(False, []), log)

    worker = threading.Thread(target=train)
    with pytest.raises(interrupt.Interrupted) as stopped:
        with interrupt.handle_interrupts():
            worker.start()
            _wait_for(lambda: log, 30.0, "the training script to start")
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the handler raises in this thread before the sleep ends
    assert stopped.value.exit_code == 143
    worker.join(timeout=5)
    assert not worker.is_alive() and result["rc"][0] == -signal.SIGTERM
