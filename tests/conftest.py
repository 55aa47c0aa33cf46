# Imported here so pytest's hypothesis plugin never has to import it late, at the terminal summary:
# after the Dask tests, a late import can trip CPython 3.11's "AST constructor recursion depth
# mismatch" when pytest rewrites hypothesis's modules (seen when running a subset of the tests).
import hypothesis  # noqa: F401


def pytest_addoption(parser):
    parser.addoption("--update-golden", action="store_true", default=False,
                     help="rewrite golden files (tests/golden/**) instead of comparing against them")


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def strong3_run(tmp_path_factory):
    """One `cvnlc verify` of the strong three-machine grid with a fault (tests/network_models.py), shared by
    the network-certificate and CCT tests: (certificate, report, output directory)."""
    from network_models import verify_strong3
    return verify_strong3(tmp_path_factory.mktemp("strong3"))
