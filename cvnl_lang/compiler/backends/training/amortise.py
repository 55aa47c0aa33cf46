"""Amortised training: instances of one template share training work.

Subsystems instantiated from one template with the same states, box and training settings but other
parameter values (vdp10's ten mu, a generated network's hundred) form a family. The family's
instances are put in a farthest-point order of their parameters; the first trains from scratch with
the full budget, every later one starts from the trained net of the nearest instance before it in
that order and is fine-tuned with the preset's ``warm_*`` budget (the Zubov solution moves smoothly
with the parameters, so a neighbour's net is a far better start than a random one). The order makes
a tree of depth about log2 of the family's size, so fine-tunings run side by side.

Every instance keeps its own weights and is certified on its own. A fine-tuned job's hash covers its
parent's, so a retrained parent retrains its children. Parameters are compared after scaling each
by its range over the family; subsystems written without a template, or alone in their family, train
as before.
"""
from __future__ import annotations

import copy
import json
import math
from typing import Any, Sequence

from cvnl_lang.compiler.ir import SubsystemIR

# the warm_* setting that replaces each budget key of a fine-tuning
WARM_KEYS = {"epochs": "warm_epochs", "lr": "warm_lr", "lbfgs_steps": "warm_lbfgs_steps", "restarts": "warm_restarts"}


def enabled(settings: dict[str, Any]) -> bool:
    """The preset (or the model) asks for warm starts: warm_epochs > 0."""
    return int(settings["training"].get("warm_epochs", 0)) > 0


def _numbers(value: Any) -> list[float] | None:
    """A parameter's value (decimal text or nested lists of it) as a flat list of floats."""
    if isinstance(value, (list, tuple)):
        out: list[float] = []
        for v in value:
            part = _numbers(v)
            if part is None:
                return None
            out.extend(part)
        return out
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return [x] if math.isfinite(x) else None


def _shape(value: Any) -> Any:
    return [_shape(v) for v in value] if isinstance(value, (list, tuple)) else None


def family_key(sub: SubsystemIR, settings: dict[str, Any]) -> str | None:
    """What instances must share to warm-start one another (None: the subsystem has no family)."""
    if sub.template is None or not enabled(settings):
        return None
    if any(_numbers(v) is None for v in sub.params.values()):
        return None
    return json.dumps({"template": sub.template, "states": sub.state_names,
                       "box": [[s.lo, s.hi] for s in sub.states], "settings": settings,
                       "params": {k: _shape(v) for k, v in sorted(sub.params.items())}}, sort_keys=True)


def parameter_vector(sub: SubsystemIR) -> list[float]:
    return [x for _, v in sorted(sub.params.items()) for x in _numbers(v)]


def _scaled(vectors: Sequence[Sequence[float]]) -> list[list[float]]:
    """Each coordinate divided by its range over the family (a constant coordinate drops out)."""
    if not vectors:
        return []
    spans = [max(col) - min(col) for col in zip(*vectors)]
    return [[x / s for x, s in zip(v, spans) if s > 0] for v in vectors]


def _distance(a: Sequence[float], b: Sequence[float]) -> float:
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b)))


def farthest_point_parents(vectors: Sequence[Sequence[float]]) -> tuple[list[int], dict[int, int]]:
    """(order, parent): a farthest-point order starting at index 0, and for each index after the first
    in that order the index of its nearest predecessor. Ties go to the lower index, so the plan is a
    function of the parameters alone."""
    points = _scaled(vectors)
    n = len(points)
    if n == 0:
        return [], {}
    order, parent = [0], {}
    nearest = [(_distance(points[i], points[0]), 0) for i in range(n)]
    remaining = set(range(1, n))
    while remaining:
        nxt = max(sorted(remaining), key=lambda i: nearest[i][0])  # max keeps the first of equals
        order.append(nxt)
        parent[nxt] = nearest[nxt][1]
        remaining.discard(nxt)
        for i in remaining:
            d = _distance(points[i], points[nxt])
            if d < nearest[i][0]:
                nearest[i] = (d, nxt)
    return order, parent


def warm_settings(settings: dict[str, Any]) -> dict[str, Any]:
    """The settings of a fine-tuning: the family's, with each budget key replaced by its warm_* value
    (never above the full budget, so a smoke run's --epochs 1 stays a smoke run)."""
    out = copy.deepcopy(settings)
    t = out["training"]
    t["epochs"] = min(int(t["warm_epochs"]), int(t["epochs"]))
    t["lbfgs_steps"] = min(int(t["warm_lbfgs_steps"]), int(t["lbfgs_steps"]))
    t["restarts"] = min(int(t["warm_restarts"]), int(t["restarts"]))
    t["lr"] = t["warm_lr"]
    out["warm_start"] = True
    return out
