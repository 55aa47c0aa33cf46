"""The certificate checker: re-derives a run's claim from certificate.json and cache/ alone.

This package is the trusted base of a cvnl certificate, kept apart from the pipeline that wrote
it (it imports nothing from ``verify.run``, ``verify.steps``, ``verify.answers``, ``verify.verifiers``, ``verify.builtin`` or the compiler's passes).
It trusts (the full list, with the rules it re-validates, is README.md beside this file):
  * the paper's Propositions 1 and 2 (argument.py states the facts they need);
  * sympy's exact rational arithmetic and differentiation (dynamics, Jacobians, Q = -(A'P + PA),
    expression equality by expansion);
  * arb ball arithmetic (python-flint) for every leaf (``verify.arb``);
  * the readers of the certificate's JSON (``arb.serialize``, ``bnb_format``, model.py here).
It does not trust any number the pipeline reports: each step's levels, Λ, p, gains, bounds and
boxes are re-derived from answers whose obligations are rebuilt here and compared exactly, and
every answer used is re-checked leaf by leaf. A refuted certificate's claim (the origin is
unstable) is re-derived by refutation.py from the model alone: exact A = Df(0), an eigenvalue
proved in Re > 0 with arb. A network certificate (``"form": "network"``) is re-derived by
network.py: its storages' local inequalities, their split of V' and its level.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

from .answers import Answers
from .argument import Argument
from .errors import CheckFailure
from .model import exact, read_model
from .refutation import derive_refutation

__all__ = ["CheckFailure", "CheckReport", "check_certificate", "check_run"]

_CANDIDATE_KEYS = ("P", "network", "polynomial")


@dataclass
class CheckReport:
    ok: bool
    failure: str | None = None          # the first step that fails, with why
    conclusions: list[str] = field(default_factory=list)
    answers_used: int = 0
    answers_listed: int = 0
    rechecked: list = field(default_factory=list)   # [(answer id, problem or None)]

    def to_json(self) -> dict:
        return {"ok": self.ok, "failure": self.failure, "conclusions": self.conclusions,
                "answers_used": self.answers_used, "answers_listed": self.answers_listed,
                "rechecked": [{"id": i, "ok": p is None, "problem": p} for i, p in self.rechecked]}


def check_run(path: str, jobs: int = 1, leaves: bool = True, on_item=None) -> CheckReport:
    """``path``: a run directory or its certificate.json."""
    if os.path.isdir(path):
        path = os.path.join(path, "certificate.json")
    try:
        with open(path, encoding="utf-8") as f:
            cert = json.load(f)
    except (OSError, UnicodeDecodeError, ValueError) as e:
        return CheckReport(False, f"certificate: cannot read {path}: {e}")
    return check_certificate(cert, os.path.dirname(os.path.abspath(path)), jobs, leaves, on_item)


def check_certificate(cert: dict, base_dir: str, jobs: int = 1, leaves: bool = True, on_item=None) -> CheckReport:
    answers = Answers(cert.get("obligations") if isinstance(cert, dict) else None, base_dir)
    report = CheckReport(False, answers_listed=len(answers.entries))
    try:
        if isinstance(cert, dict) and cert.get("result") == "refuted":   # refutation.py: no answers needed
            report.conclusions = derive_refutation(cert, read_model(cert))
            report.ok = True
            return report
        if not isinstance(cert, dict) or cert.get("result") != "certified":
            raise CheckFailure("result", "the certificate claims neither a certified region nor a refutation")
        if cert.get("form") == "network":     # network.py: V = Σ S_i + Σ U_e, one level
            from .network import derive_network
            report.conclusions = derive_network(cert, read_model(cert), answers)
        else:
            arg = Argument(cert, read_model(cert), answers)
            _derive(cert, arg)
            report.conclusions = arg.conclusions
    except CheckFailure as f:
        report.failure = str(f)
        report.answers_used = len(answers.used)
        return report
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, ZeroDivisionError) as e:
        report.failure = f"certificate: malformed ({type(e).__name__}: {e})"
        return report
    report.answers_used = len(answers.used)
    if leaves:
        def note(id_, problem):
            report.rechecked.append((id_, problem))
            if on_item is not None:
                on_item(id_, problem)
        failures = answers.recheck_used(jobs, note)
        if failures:
            report.failure = "leaves: " + failures[0]
            return report
    report.ok = True
    return report


def _derive(cert: dict, arg: Argument) -> None:
    m = arg.m
    region = cert["region"]
    if set(region) != set(m.names):
        raise CheckFailure("region", "the region must name every subsystem")
    kinds = {r["candidate"] for r in region.values()}
    steps_named = {r.get("step") for r in region.values()}
    if len(kinds) != 1 or len(steps_named) != 1:
        raise CheckFailure("region", "every subsystem's set must come from one step and one kind of candidate")
    kind, region_step = kinds.pop(), steps_named.pop()
    for n, r in region.items():
        stated = cert["candidates"].get(kind, {}).get(n)
        if stated is None or any(r.get(k) != stated.get(k) for k in _CANDIDATE_KEYS):
            raise CheckFailure("region", f"the candidate of {n} is not the one the obligations use")
    levels = {n: exact(r["level"], f"region level of {n}") for n, r in region.items()}
    vacuous = sorted(n for n, c in levels.items() if c <= 0)
    if vacuous:   # {V_i <= 0} is the origin alone: true, but no region of attraction
        raise CheckFailure("region", f"the level of {', '.join(vacuous)} is not positive: the claimed set is "
                           "not a region")
    steps = [s for s in cert["steps"] if isinstance(s, dict)]
    local = [s for s in steps if s.get("name") == "local" and s.get("ok")]
    if len(local) != 1:
        raise CheckFailure("local", "one certified Step 1 record is needed")
    p = arg.local(local[0])
    bounds = local[0].get("bounds") or {}

    iso = cert.get("isolated") or {}
    # The isolated claims are conclusions of their own: the region's argument below reads none of
    # them, so one marked not ok claims nothing and is only counted.
    unclaimed = []
    for k in ["quadratic"] + ([kind] if kind != "quadratic" else []):
        unclaimed += [f"{k} {n}" for n in m.names if not ((iso.get(k) or {}).get(n) or {}).get("ok")]
        for n in m.names:
            claim = (iso.get(k) or {}).get(n)
            if claim is None:
                raise CheckFailure(f"isolated {k}", f"no isolated {k} claim for {n}")
            lam_q = exact(bounds[n]["lam_min_Q"], "lam_min_Q") if n in bounds else None
            q_outer = exact(iso["quadratic"][n]["outer"], "quadratic outer level") if k != "quadratic" else None
            arg.isolated(k, n, claim, lam_q, q_outer)

    if unclaimed:
        arg.conclusions.append(f"isolated: {len(unclaimed)} claims not made (marked not ok; the region does not "
                               f"rest on them): {', '.join(unclaimed[:8])}{' ...' if len(unclaimed) > 8 else ''}")
    if region_step == "local":
        if levels != p:
            raise CheckFailure("region", "the region's levels are not Step 1's p")
        return
    quad = _chosen(steps, "quadratic", region_step if kind == "quadratic" else None)
    q_start = arg.chain(quad, "quadratic", p)
    if kind == "quadratic":
        start = q_start
    else:
        learned = _chosen(steps, kind, region_step)
        targets = arg.learned_targets(kind, q_start, learned.get("target"))
        start = arg.chain(learned, kind, targets)
    if levels != start:
        raise CheckFailure("region", "the region's levels are not the start levels of the chain that certifies them")
    arg.conclusions.append("region: every trajectory from the certified set converges to the origin")


def _chosen(steps: list, kind: str, name: str | None) -> dict:
    """The certified step of ``kind`` the argument rests on: the one named, else the chosen one."""
    prefix = f"reach({kind})"
    found = [s for s in steps if str(s.get("name", "")).split("/")[0] == prefix and s.get("ok")
             and (s.get("name") == name if name is not None else s.get("chosen"))]
    if len(found) != 1:
        raise CheckFailure(prefix, f"one certified {prefix} step is needed, found {len(found)}")
    return found[0]
