"""`cvnlc train`: run the generated training scripts in parallel processes.

Each distinct subsystem's script runs as its own process with one torch thread, reporting epochs
as JSON lines that drive a rich progress bar per subsystem and one overall on a terminal; in a log,
a line when each job starts and ends and one with the jobs done/running/waiting and an ETA (the
heartbeat of ``cvnl_lang.progress`` repeats it while the jobs run). A job whose weights
already carry its content hash is skipped; a killed job resumes from its last epoch checkpoint
(the scripts keep it in WEIGHTS/.ckpt), because the scripts draw every epoch's points from a seed
of their own. A job that warm-starts from another (amortise.py) waits for it; the cores a waiting
job leaves free go to the restarts of the jobs that can run.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path

from cvnl_lang import interrupt
from cvnl_lang import progress as reporting
from cvnl_lang.compiler.backends.training.emit import TrainingJob, emit_training_scripts
from cvnl_lang.diagnostics import Diagnostic, ModelError
from cvnl_lang.parent_watch import die_with_parent_preexec
from cvnl_lang.train.weights import read_meta

THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def job_is_current(job: TrainingJob, weights_dir: Path) -> bool:
    """True when every subsystem of the job has weights whose metadata carries the job's hash."""
    for sub in job.subsystems:
        pt = weights_dir / f"{sub}.pt"
        meta = read_meta(pt)
        if not pt.is_file() or meta is None or meta.get("hash") != job.hash:
            return False
    return True


def _epochs_in_all(job) -> int:
    """Epochs over all restarts: the scripts count their progress that way."""
    t = job.settings["training"]
    return int(t["epochs"]) * int(t.get("restarts", 1))


class _Progress:
    """Training progress: rich bars on a terminal; in a log (stderr not a terminal) a line when each
    job starts and ends, and a line with how many jobs are done, running and waiting and an ETA
    (at each job's end, and from the heartbeat of ``cvnl_lang.progress`` while jobs run); or silence.
    The ETA is the epochs left at the pace of the epochs done so far (all running jobs together)."""

    def __init__(self, enabled: bool, jobs: list[TrainingJob]):
        self.bars = None
        self.enabled = enabled
        self.lock = threading.Lock()
        self.lines = enabled and not sys.stderr.isatty()
        self.reporter = reporting.current() if enabled else reporting.SilentReporter()
        self.subsystems = {j.name: ", ".join(j.subsystems) for j in jobs}
        self.epochs_total = {j.name: _epochs_in_all(j) for j in jobs}
        self.epochs_done: dict[str, int] = {}
        self.state: dict[str, str] = {}      # job -> waiting | running | done | skipped | failed
        self.started_epochs_at: float | None = None
        self._activity = self.act = None
        if not enabled or self.lines:
            return
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)
        # stderr through rich, so that other progress lines print above the bars
        self.bars = Progress(TextColumn("{task.description:<18}"), BarColumn(), MofNCompleteColumn(),
                             TextColumn("{task.fields[status]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                             transient=False, redirect_stdout=False, redirect_stderr=True)
        self.total = self.bars.add_task("overall", total=len(jobs), status="")
        self.tasks = {j.name: self.bars.add_task(", ".join(j.subsystems), total=_epochs_in_all(j), status="waiting")
                      for j in jobs}

    def __enter__(self):
        self._activity = self.reporter.activity("training")
        self.act = self._activity.__enter__()
        if self.bars is not None:
            self._live = self.reporter.live_display()
            self._live.__enter__()
            self.bars.start()
        return self

    def __exit__(self, *exc):
        if self.bars is not None:
            self.bars.stop()
            self._live.__exit__(*exc)
        self._activity.__exit__(*exc)

    # ---- counts ---------------------------------------------------------------------------------

    def summary(self) -> str:
        """"2/5 jobs done, 2 running, 1 waiting; epochs 40/100" (skipped jobs count as done)."""
        with self.lock:
            states = dict(self.state)
            done_epochs, total_epochs = self._epochs()
        finished = sum(1 for j in states if states[j] in ("done", "skipped", "failed"))
        running = sum(1 for j in states if states[j] == "running")
        waiting = sum(1 for j in states if states[j] == "waiting")
        failed = sum(1 for j in states if states[j] == "failed")
        text = f"{finished}/{len(states)} jobs done, {running} running, {waiting} waiting"
        if failed:
            text += f", {failed} failed"
        if total_epochs:
            text += f"; epochs {done_epochs}/{total_epochs}"
        return text

    def _epochs(self) -> tuple[int, int]:
        """(epochs done, epochs in all) over the jobs that train in this run."""
        jobs = [j for j in self.state if self.state[j] != "skipped"]
        done = sum(self.epochs_total.get(j, 0) if self.state[j] in ("done", "failed") else self.epochs_done.get(j, 0)
                   for j in jobs)
        return done, sum(self.epochs_total.get(j, 0) for j in jobs)

    def _names(self, job: TrainingJob) -> str:
        return self.subsystems.get(job.name) or ", ".join(job.subsystems)

    def eta(self) -> float | None:
        with self.lock:
            done, total = self._epochs()
            since = self.started_epochs_at
        if since is None:
            return None
        return reporting.eta_from_rate(done, total, time.perf_counter() - since)

    def _refresh(self, lasting: bool) -> None:
        text, eta = self.summary(), self.eta()
        eta = eta if eta else None   # all done: no ETA to give
        if self.act is not None:
            self.act.update(text, eta)
        if lasting and self.lines:
            self.reporter.line("training: " + text + (f", ETA ~{reporting.duration(eta)}" if eta is not None else ""))

    # ---- events ---------------------------------------------------------------------------------

    def plan(self, job: TrainingJob, state: str) -> None:
        with self.lock:
            self.state[job.name] = state

    def started(self, job: TrainingJob, workers: int) -> None:
        if not self.enabled:
            return
        with self.lock:
            self.state[job.name] = "running"
            if self.started_epochs_at is None:
                self.started_epochs_at = time.perf_counter()
        if self.lines:
            self.reporter.line(f"{self._names(job)}: training started ({self.epochs_total.get(job.name, '?')} epochs "
                               f"over {_restarts(job)} restart(s), {workers} worker(s))")
        self._refresh(lasting=False)

    def update(self, job: TrainingJob, event: dict) -> None:
        if not self.enabled:
            return
        kind = event.get("event")
        with self.lock:
            if kind in ("epoch", "resume"):
                self.epochs_done[job.name] = int(event.get("epoch", 0))
                if event.get("epochs"):  # the script's own count (warm starts train fewer)
                    self.epochs_total[job.name] = int(event["epochs"])
            elif kind in ("done", "skipped", "failed"):
                self.state[job.name] = kind
        self._refresh(lasting=False)
        if self.lines:
            if kind in ("done", "skipped", "failed"):
                what = {"done": lambda: f"trained (held-out residual {event['residual_holdout']:.2e}, "
                                        f"data MSE {event['data_mse_holdout']:.2e}, {event['seconds']:.0f} s)",
                        "skipped": lambda: "unchanged, skipped", "failed": lambda: "FAILED"}[kind]()
                self.reporter.line(f"{self._names(job)}: {what}")
                if kind != "skipped":
                    self._refresh(lasting=True)
            return
        if self.bars is None:
            return
        with self.lock:
            task = self.tasks[job.name]
            if kind == "data":
                self.bars.update(task, status=f"data ready ({event.get('seconds', 0):.1f}s)")
            elif kind == "resume":
                self.bars.update(task, completed=event["epoch"], status=f"resumed at epoch {event['epoch']}")
            elif kind == "epoch":
                self.bars.update(task, completed=event["epoch"],
                                 status=f"loss {event['loss']:.2e} residual {event['residual']:.2e}")
            elif kind == "done":
                self.bars.update(task, status=f"done: residual {event['residual_holdout']:.2e} "
                                              f"data {event['data_mse_holdout']:.2e}")
                self.bars.advance(self.total)
            elif kind == "skipped":
                self.bars.update(task, completed=self.bars.tasks[task].total, status="unchanged (skipped)")
                self.bars.advance(self.total)
            elif kind == "failed":
                self.bars.update(task, status="[red]failed[/red]")
                self.bars.advance(self.total)


def _report_line(job: TrainingJob, line: str, progress: _Progress, log) -> None:
    """One line of a script's --progress jsonl output: logged and shown (other lines are ignored)."""
    try:
        event = json.loads(line)
    except ValueError:
        return
    event["job"] = job.name
    log.append(event)
    progress.update(job, event)


def _run_job(job: TrainingJob, weights_dir: Path, progress: _Progress, log, workers: int = 1,
             cache_dir: Path | None = None) -> tuple[int, str]:
    stopped_by = interrupt.is_interrupted()
    if stopped_by:  # a job still queued when the command was stopped: do not start it
        return 128 + stopped_by, "interrupted"
    cmd = _job_command(job, weights_dir, workers, cache_dir)
    progress.started(job, workers)
    env = dict(os.environ, **THREAD_ENV)
    # The script dies with this thread (which waits for it) even on kill -9 of cvnlc; on SIGTERM or
    # Ctrl-C of cvnlc it is terminated, keeping the checkpoint of its last finished epoch for a resume.
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=die_with_parent_preexec(os.getpid()))
    token = interrupt.stop_on_interrupt(proc.terminate)
    stderr_chunks: list[str] = []
    reader = threading.Thread(target=lambda: stderr_chunks.append(proc.stderr.read()), daemon=True)
    reader.start()
    try:
        for line in proc.stdout:
            _report_line(job, line, progress, log)
        rc = proc.wait()
    except BaseException:
        proc.terminate()
        proc.wait()
        raise
    finally:
        interrupt.forget(token)
    reader.join()
    return rc, "".join(stderr_chunks)


def _job_command(job: TrainingJob, weights_dir: Path, workers: int = 1, cache_dir: Path | None = None) -> list[str]:
    return [sys.executable, str(job.script), "--out", str(weights_dir), "--progress", "jsonl",
            "--cache", str(cache_dir or weights_dir / ".cache"), "--workers", str(workers), *job.args]


def _restarts(job: TrainingJob) -> int:
    return max(1, int(job.settings["training"].get("restarts", 1)))


def _parent_failed(job: TrainingJob) -> tuple[int, str]:
    return 1, f"not run: {job.name} starts from {job.parent}'s net, whose training failed"


def _run_local(todo: list[TrainingJob], weights_dir: Path, progress: _Progress, log, jobs: int,
               cache_dir: Path | None = None) -> dict[str, tuple[int, str]]:
    """The stale jobs on this machine, at most ``jobs`` processes at once; a job whose parent is
    among them starts once the parent has finished (and not at all if it failed)."""
    names = {j.name for j in todo}
    pending, results, free = list(todo), {}, max(1, int(jobs))
    running: dict = {}
    with ThreadPoolExecutor(max_workers=free) as pool:
        while pending or running:
            for job in [j for j in pending if j.parent in names and j.parent in results and results[j.parent][0] != 0]:
                pending.remove(job)
                results[job.name] = _parent_failed(job)
            ready = [j for j in pending if j.parent not in names or j.parent in results]
            for i, job in enumerate(ready):
                if free <= 0:
                    break
                workers = max(1, min(_restarts(job), free // (len(ready) - i)))
                pending.remove(job)
                free -= workers
                running[pool.submit(_run_job, job, weights_dir, progress, log, workers, cache_dir)] = (job, workers)
            if not running and not pending:  # the last ones were children of a failed job
                break
            if not running:  # cannot happen: parents come before children in a tree
                raise RuntimeError(f"training jobs wait on one another: {[j.name for j in pending]}")
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                job, workers = running.pop(future)
                free += workers
                results[job.name] = future.result()
    return results


def _run_on_cluster(todo: list[TrainingJob], weights_dir: Path, progress: _Progress, log, executor,
                    cache_dir: Path | None = None) -> dict[str, tuple[int, str]]:
    """The stale jobs as tasks of a Dask cluster (``executor.run_commands``), in waves: a job goes in
    the wave after its parent's. Progress is reported when each finishes (its JSON lines come back
    with it)."""
    names = {j.name for j in todo}
    pending, results = list(todo), {}
    while pending:
        wave = [j for j in pending if j.parent not in names or j.parent in results]
        for job in wave:
            pending.remove(job)
        runnable = []
        for job in wave:
            if job.parent in results and results[job.parent][0] != 0:
                results[job.name] = _parent_failed(job)
            else:
                runnable.append(job)
        for job in runnable:
            progress.started(job, 1)
        answers = executor.run_commands([(_job_command(job, weights_dir, 1, cache_dir), THREAD_ENV)
                                         for job in runnable])
        for job, (rc, stdout, stderr) in zip(runnable, answers):
            for line in stdout.splitlines():
                _report_line(job, line, progress, log)
            results[job.name] = (rc, stderr)
    return results


def train_all(ir, out_dir: Path, jobs: int = 2, overrides: dict | None = None, progress: bool = True,
              preset: str | None = None, log: list | None = None, executor=None,
              amortised: bool = True) -> dict[str, Path]:
    """Emit the scripts, run those whose weights are stale, and return {subsystem: weights .pt}.

    Weights land in OUT/weights/<subsystem>.pt (+ .json). ``log`` (a list) receives every
    progress event, ``{"event": "skipped", "job": ...}`` included, for callers and tests.
    ``executor`` (a DaskExecutor): the scripts run as tasks of its cluster instead of local processes.
    ``amortised=False``: every instance of a template trains from scratch (no warm starts).
    """
    out_dir = Path(out_dir)
    weights_dir = out_dir / "weights"
    planned = emit_training_scripts(ir, out_dir, preset=preset, overrides=overrides, amortised=amortised)
    run_jobs(planned, weights_dir, jobs=jobs, progress=progress, log=log, executor=executor)
    return {sub: weights_dir / f"{sub}.pt" for job in planned for sub in job.subsystems}


def run_jobs(planned: list[TrainingJob], weights_dir: Path, *, jobs: int = 2, progress: bool = True,
             log: list | None = None, executor=None, cache_dir: Path | None = None) -> None:
    """Run the jobs whose weights in ``weights_dir`` are stale (a child after its parent); raises a
    ModelError naming every job that failed."""
    weights_dir = Path(weights_dir)
    weights_dir.mkdir(parents=True, exist_ok=True)
    events = log if log is not None else []
    current = [job_is_current(job, weights_dir) for job in planned]
    todo = [job for job, fresh in zip(planned, current) if not fresh]
    failures: list[Diagnostic] = []
    with reporting.session(enabled=progress):
        if progress:
            reporting.current().phase(f"training: {len(todo)} of {len(planned)} job(s) to run"
                                      + (f", {len(planned) - len(todo)} unchanged" if len(todo) < len(planned) else ""))
        with _Progress(progress, planned) as bars:
            for job, fresh in zip(planned, current):
                bars.plan(job, "skipped" if fresh else "waiting")
            for job, fresh in zip(planned, current):
                if fresh:
                    events.append({"event": "skipped", "job": job.name})
                    bars.update(job, {"event": "skipped"})
            if executor is not None and todo:
                by_name = _run_on_cluster(todo, weights_dir, bars, events, executor, cache_dir)
            else:
                by_name = _run_local(todo, weights_dir, bars, events, jobs, cache_dir)
            for job in todo:
                rc, err = by_name[job.name]
                if rc != 0 or not job_is_current(job, weights_dir):
                    bars.update(job, {"event": "failed"})
                    tail = [l for l in err.strip().splitlines() if l.strip()][-3:]
                    failures.append(Diagnostic("E330", f"training {', '.join(job.subsystems)} failed (exit {rc})",
                                               None, notes=tuple(tail) + (f"script: {job.script}",)))
    if failures:
        raise ModelError(failures)
