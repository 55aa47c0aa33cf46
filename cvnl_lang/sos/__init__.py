"""SOS Lyapunov functions by the expanding-interior method (the paper's comparison column).

    from cvnl_lang.sos import sos_lyapunov, SOSResult
    result = sos_lyapunov(f, x, P, degree=6, multiplier_degree=4, box=[(-2.5, 2.5), (-5.5, 5.5)])
    result.V, result.terms, result.claimed_level   # the level is an SDP claim, not a proof

cvxpy is imported lazily by the submodules, so importing this package stays cheap.
"""
from cvnl_lang.sos.result import SOSResult

__all__ = ["sos_lyapunov", "SOSResult", "sos_candidates"]


def sos_lyapunov(*args, **kwargs) -> SOSResult:
    from cvnl_lang.sos.expanding_interior import sos_lyapunov as run
    return run(*args, **kwargs)


sos_lyapunov.__doc__ = "See cvnl_lang.sos.expanding_interior.sos_lyapunov."


def sos_candidates(*args, **kwargs) -> dict:
    from cvnl_lang.sos.model import sos_candidates as run
    return run(*args, **kwargs)


sos_candidates.__doc__ = "See cvnl_lang.sos.model.sos_candidates."
