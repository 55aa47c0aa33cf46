"""Test marks shared by the test modules (``pytest -m "not slow"`` is the fast subset)."""
import pytest


def fast_first(values, fast: int = 1, ids=None):
    """pytest.param per value for a parametrize list: the first ``fast`` stay in the fast subset,
    the others are marked slow (the full suite runs them all). ``ids``: a function of the value."""
    return [pytest.param(v, marks=() if k < fast else pytest.mark.slow, id=None if ids is None else ids(v))
            for k, v in enumerate(values)]
