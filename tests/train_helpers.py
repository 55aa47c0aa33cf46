"""Small models for the training tests (shared by tests/test_train_*.py)."""
from __future__ import annotations

from dataclasses import replace

from cvnl_lang.compiler.ir import LyapunovIR, SystemIR
try:  # pytest puts tests/ on sys.path (no package); scripts run from the repo root see `tests.`
    from ir_fixtures import toy2, vdp10
except ImportError:  # pragma: no cover
    from tests.ir_fixtures import toy2, vdp10

# A tiny fast-preset configuration: seconds, not minutes, per script.
TINY = {"hidden": [8, 8], "activation": "tanh", "preset": "fast",
        "zubov": {"alpha": "0.1", "psi": "alpha * (1 + W) * norm2(x)"},
        "training": {"seed": 3, "fast": {"epochs": 2, "collocation": 512, "batch": 256, "data": 64,
                                         "boundary_batch": 32, "lbfgs_steps": 3, "lbfgs_points": 256, "holdout_data": 32,
                                         "holdout_collocation": 256, "data_horizon": "10", "data_dt": "0.05"}}}


def toy2_neural(settings: dict | None = None) -> SystemIR:
    ir = toy2()
    names = tuple(s.name for s in ir.subsystems)
    return replace(ir, lyapunov=ir.lyapunov + (LyapunovIR("neural", names, settings or TINY),))


def vdp10_tiny() -> SystemIR:
    return vdp10(3, neural=TINY)
