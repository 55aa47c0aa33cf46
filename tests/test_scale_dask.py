"""The Dask executor: obligations pickle and round-trip, and a two-worker LocalCluster (loopback
only) gives the same certificate as the local executor on a small generated network."""
from __future__ import annotations

import json

import pytest

distributed = pytest.importorskip("distributed")

from cvnl_lang.cli import main  # noqa: E402
from cvnl_lang.generate import vdp_network  # noqa: E402
from cvnl_lang.verify.executors import DaskExecutor, check_round_trip, local_cluster  # noqa: E402

pytestmark = pytest.mark.slow


class SpyExecutor:
    """Runs sup_many locally and keeps every batch it was given."""

    def __init__(self):
        self.batches, self.prove_batches = [], []

    def sup_many(self, obs, tol, options):
        from cvnl_lang.verify.builtin import sup
        self.batches.append((list(obs), tol, options))
        return [sup(o, tol, options) for o in obs]

    def prove_many(self, obs, options):
        from cvnl_lang.verify.builtin import prove
        self.prove_batches.append((list(obs), options))
        return [prove(o, options) for o in obs]


def _certificate_core(out_dir):
    cert = json.loads((out_dir / "certificate.json").read_text())
    steps = [{k: s.get(k) for k in ("name", "ok", "levels", "scale")} for s in cert["steps"]]
    answers = sorted((o["id"], o["answer"], o.get("bound")) for o in cert["obligations"])
    return cert["result"], cert["region"], steps, answers


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    path = tmp_path_factory.mktemp("net") / "vdp4.net"
    path.write_text(vdp_network(4, seed=1))
    return path


@pytest.fixture(scope="module")
def local_run(model, tmp_path_factory):
    from cvnl_lang.verify.run.job import verify_model
    out = tmp_path_factory.mktemp("local")
    spy = SpyExecutor()
    rc = verify_model(model, out, plots=False, executor=spy).exit_code
    return rc, out, spy


def test_obligations_round_trip_through_pickle(local_run):
    rc, _, spy = local_run
    assert rc == 0
    obs = [o for batch, _, _ in spy.batches for o in batch] + [o for batch, _ in spy.prove_batches for o in batch]
    assert len(obs) >= 4
    check_round_trip(obs)
    # what a worker receives is what the local run decided on: same goal, region and weights
    import cloudpickle
    for ob in obs[:8]:
        copy = cloudpickle.loads(cloudpickle.dumps(ob))
        assert copy.id == ob.id and copy.goal == ob.goal and copy.bound == ob.bound
        assert [(c.expr, c.lo, c.hi) for c in copy.region] == [(c.expr, c.lo, c.hi) for c in ob.region]


def test_two_worker_cluster_gives_the_local_certificate(model, local_run, tmp_path):
    from cvnl_lang.verify.builtin import prove, sup
    rc_local, out_local, spy = local_run
    with local_cluster(n_workers=2) as executor:
        assert executor.workers() == 2
        assert spy.batches or spy.prove_batches  # the run did send batches to its executor
        # one batch of each, query by query: the worker's answer is the local one
        if spy.batches:
            batch, tol, options = spy.batches[0]
            remote = executor.sup_many(batch, tol, options)
            for ob, r in zip(batch, remote):
                here = sup(ob, tol, options)
                assert (r.upper, r.lower, r.empty) == (here.upper, here.lower, here.empty), ob.id
        if spy.prove_batches:
            batch, options = spy.prove_batches[0]
            remote = executor.prove_many(batch, options)
            assert [r.status for r in remote] == [prove(o, options).status for o in batch]
        # the whole run through `cvnlc verify --scheduler ADDRESS` (a client of its own)
        out = tmp_path / "dask"
        address = executor.client.scheduler.address
        assert address.startswith("tcp://127.0.0.1:")
        rc = main(["verify", str(model), "-o", str(out), "--no-plots", "--scheduler", address])
    assert rc == rc_local == 0
    assert _certificate_core(out) == _certificate_core(out_local)


def test_unreachable_scheduler_is_a_tool_diagnostic():
    from cvnl_lang.diagnostics import ToolMissing
    with pytest.raises(ToolMissing) as e:
        DaskExecutor("tcp://127.0.0.1:9", connect_timeout_s=2)
    assert e.value.diagnostics[0].code == "E411"


def test_training_runs_as_tasks_of_a_two_worker_cluster(tmp_path):
    """`cvnlc train --scheduler`: the scripts run on the cluster's workers; the weights are the
    ones a local run writes (same hash, loadable with weights_only=True)."""
    import torch
    from cvnl_lang.train.runner import train_all
    from cvnl_lang.train.weights import read_meta
    from train_helpers import toy2_neural
    ir = toy2_neural()
    local_log: list = []
    local = train_all(ir, tmp_path / "local", jobs=2, overrides={"epochs": 1}, progress=False, log=local_log)
    with local_cluster(n_workers=2) as executor:
        log: list = []
        paths = train_all(ir, tmp_path / "dask", overrides={"epochs": 1}, progress=False, log=log, executor=executor)
        assert sorted(e["job"] for e in log if e["event"] == "done") == ["A", "B"]
        # unchanged: skipped without sending anything
        again: list = []
        train_all(ir, tmp_path / "dask", overrides={"epochs": 1}, progress=False, log=again, executor=executor)
        assert sorted(e["job"] for e in again if e["event"] == "skipped") == ["A", "B"]
    for sub, p in paths.items():
        assert read_meta(p)["hash"] == read_meta(local[sub])["hash"]
        state = torch.load(p, weights_only=True)
        here = torch.load(local[sub], weights_only=True)
        assert set(state) == set(here)
        # the scripts seed everything from the settings: the same numbers wherever they run
        assert all(torch.equal(state[k], here[k]) for k in state)
