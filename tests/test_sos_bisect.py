"""The level bisection shared by the γ- and β-steps (pure: no SDP)."""
from __future__ import annotations

import pytest

from cvnl_lang.sos.steps import bisect


def threshold(limit: float, calls: list):
    def feasible(t):
        calls.append(t)
        return ("certificate at", t) if t <= limit else None
    return feasible


@pytest.mark.parametrize("guess", [1e-3, 0.5, 3.6, 3.7, 3.8, 50.0, 1e4])
def test_finds_the_threshold_from_any_guess(guess):
    calls = []
    t, found = bisect(threshold(3.7, calls), guess, 1e-3, max_high=1e6, min_low=1e-9)
    assert 3.7 * (1 - 2e-3) <= t <= 3.7
    assert found == ("certificate at", t)  # the multipliers belong to the returned level
    assert len(calls) < 45


def test_a_guess_near_the_answer_is_cheap():
    calls = []
    bisect(threshold(3.7, calls), 3.65, 1e-3, max_high=1e6, min_low=1e-9)
    assert len(calls) <= 10


def test_nothing_feasible_and_everything_feasible():
    assert bisect(lambda t: None, 1.0, 1e-3, max_high=1e6, min_low=1e-9) == (None, None)
    t, found = bisect(lambda t: t, 1.0, 1e-3, max_high=1e3, min_low=1e-9)
    assert t == 1e3 and found == t
