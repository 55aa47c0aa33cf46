"""Why Step 1 failed: the linearised network's rightmost eigenvalue, proved unstable or not.

linearise.py builds the network Jacobian at the origin (exact rationals and a sparse float copy),
spectrum.py finds its rightmost eigenvalue in floating point, enclose.py proves an eigenvalue
enclosure in ball arithmetic, and diagnose.py turns the three into the run's result and notes:
before any step (``refute_if_unstable``: a proved unstable linearisation refutes at once) and after
a Step 1 failure (``diagnose_local_failure``). smooth.py checks that the vector field is smooth near
the origin (Lyapunov's indirect method needs it); record.py writes what certificate.json states of
a refutation (the exact A and a rational box holding the eigenvalue) for `cvnlc recheck`.
"""
from cvnl_lang.verify.stability.diagnose import Diagnosis, diagnose_local_failure, refute_if_unstable

__all__ = ["Diagnosis", "diagnose_local_failure", "refute_if_unstable"]
