"""Executors: where independent verifier calls run. ``DaskExecutor`` sends them to a Dask cluster.

The pipeline hands an executor the independent queries of one reach iteration
(``BuiltinVerifier.sup_many`` -> ``executor.sup_many(obs, tol, options)``). Each obligation
travels as a pickle (sympy expressions, numpy weight arrays, exact Fractions: all picklable, and
``check_round_trip`` shows it) and each worker runs exactly the local
``cvnl_lang.verify.builtin.sup`` / ``prove`` on it, with one torch thread. So a cluster answers
what the local process would, result for result, in the order given: the executor only changes
where the work runs, never what is proved. An executor is a ``contract.Executor``; its results are
the built-in verifier's own (``builtin.SupResult`` / ``builtin.ProofResult``), which
``BuiltinVerifier`` turns into the contract's.

Public API::

    DaskExecutor(address_or_client, *, connect_timeout_s=10.0)
        .sup_many(obs, tol, options) -> list[builtin.SupResult]
        .prove_many(obs, options) -> list[builtin.ProofResult]
        .run_commands([(cmd, env)]) -> [(rc, stdout, stderr)]   # training scripts (`cvnlc train --scheduler`)
        .close();  usable as a context manager
    local_cluster(n_workers=2) -> context manager yielding a DaskExecutor on a loopback LocalCluster
    check_round_trip(obligations) -> None   # raises if a (cloud)pickle round trip changes one

Workers need cvnl installed (the task functions are pickled by reference to this module).
"""
from __future__ import annotations

import contextlib
import pickle
import weakref

from cvnl_lang.diagnostics import Diagnostic, ToolMissing

E_DASK_MISSING = "E410"       # dask.distributed is not installed
E_SCHEDULER = "E411"          # the scheduler address cannot be reached


def _one_thread() -> None:
    """Dask workers share their process's cores between tasks: one torch thread per task."""
    import torch
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)


def _sup_task(ob, tol, options):
    from cvnl_lang.verify.builtin import sup
    _one_thread()
    return sup(ob, tol, options)


def _prove_task(ob, options):
    from cvnl_lang.verify.builtin import prove
    _one_thread()
    return prove(ob, options)


def _command_task(cmd, env_updates):
    """Run one training script on a worker: (exit code, stdout, stderr). The script and its output
    directory must be on a file system the worker shares (true for a LocalCluster)."""
    import os
    import subprocess
    proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, **env_updates))
    return proc.returncode, proc.stdout, proc.stderr


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise ToolMissing(Diagnostic(
            E_DASK_MISSING, "--scheduler needs dask.distributed, which is not installed",
            hint='pip install "cvnl[dist]"  (or: pip install "dask[distributed]")')) from None
    return distributed


class DaskExecutor:
    """Runs verifier calls on a ``dask.distributed`` cluster; results in the order of the inputs."""

    name = "dask"

    def __init__(self, address_or_client, *, connect_timeout_s: float = 10.0):
        distributed = _import_distributed()
        if isinstance(address_or_client, distributed.Client):
            self.client, self._owns_client = address_or_client, False
        else:
            address = str(address_or_client)
            try:
                self.client = distributed.Client(address, timeout=connect_timeout_s, set_as_default=False)
            except (OSError, TimeoutError, ValueError) as e:
                raise ToolMissing(Diagnostic(
                    E_SCHEDULER, f"cannot reach the Dask scheduler at {address}: {type(e).__name__}: {e}",
                    hint="start one with `dask scheduler` and workers with `dask worker ADDRESS`")) from None
            self._owns_client = True
            # `cvnlc verify --scheduler` never calls close(): disconnect when the executor goes away
            self._finalizer = weakref.finalize(self, self.client.close)

    def _run(self, fn, obs, *args) -> list:
        obs = list(obs)
        if not obs:
            return []
        # pure=False: obligations are not hashed for dask's key (tokenising sympy trees costs more
        # than it saves); the ledger already memoises answers by content.
        futures = self.client.map(fn, obs, *[[a] * len(obs) for a in args], pure=False)
        try:
            return self.client.gather(futures)
        finally:
            for f in futures:
                f.release()

    def sup_many(self, obs, tol: float, options=None) -> list:
        return self._run(_sup_task, obs, tol, options)

    def prove_many(self, obs, options=None) -> list:
        return self._run(_prove_task, obs, options)

    def run_commands(self, commands) -> list:
        """[(cmd, env_updates)] -> [(exit code, stdout, stderr)], one task per command (training
        scripts: each is its own process with one torch thread, wherever the cluster runs it)."""
        commands = list(commands)
        if not commands:
            return []
        futures = [self.client.submit(_command_task, cmd, env, pure=False) for cmd, env in commands]
        try:
            return self.client.gather(futures)
        finally:
            for f in futures:
                f.release()

    def workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    def close(self) -> None:
        if self._owns_client:
            self._finalizer()  # closes the client once, however often close() is called

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


@contextlib.contextmanager
def local_cluster(n_workers: int = 2):
    """A DaskExecutor on a LocalCluster of ``n_workers`` single-threaded worker processes,
    listening on loopback only; closed on exit."""
    distributed = _import_distributed()
    cluster = distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=None)
    try:
        client = distributed.Client(cluster, set_as_default=False)
        try:
            yield DaskExecutor(client)
        finally:
            client.close()
    finally:
        cluster.close()


def check_round_trip(objs) -> None:
    """Raise ValueError unless every obligation survives pickle and cloudpickle unchanged: the same
    content digest as the ledger's memo key (id, box, region, goal, bound, weights) and a
    structurally equal sympy goal. (Pickled bytes are not compared: sympy's caches make them
    differ between equal expressions.)"""
    from cvnl_lang.verify.answers.entry import obligation_key
    try:
        import cloudpickle
    except ImportError:
        cloudpickle = None
    for ob in objs:
        for dumps in [pickle.dumps] + ([cloudpickle.dumps] if cloudpickle is not None else []):
            copy = pickle.loads(dumps(ob))
            if obligation_key(copy) != obligation_key(ob) or copy.goal != ob.goal:
                raise ValueError(f"obligation {ob.id} changes in a pickle round trip")
