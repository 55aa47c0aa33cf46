"""Runners in preference order: dReal (delta-complete, native tanh), then z3, then cvc5."""
from __future__ import annotations

from cvnl_lang.verify.runners.base import Runner
from cvnl_lang.verify.runners.bindings import Cvc5Runner, Z3Runner
from cvnl_lang.verify.runners.dreal import DrealRunner

RUNNERS: tuple[type[Runner], ...] = (DrealRunner, Z3Runner, Cvc5Runner)


def all_runners() -> list[Runner]:
    return [cls() for cls in RUNNERS]


def get_runner(name: str) -> Runner:
    for cls in RUNNERS:
        if cls.name == name:
            return cls()
    raise KeyError(name)


def available_runners() -> list[Runner]:
    return [r for r in all_runners() if r.available()]
