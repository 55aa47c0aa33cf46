"""Why Step 1 failed: the linearised network's rightmost eigenvalue, proved unstable or not.

linearise.py builds the network Jacobian at the origin (exact rationals and a sparse float copy),
spectrum.py finds its rightmost eigenvalue in floating point, enclose.py proves an eigenvalue
enclosure in ball arithmetic, and diagnose.py turns the three into the run's result and notes.
"""
from cvnl_lang.verify.stability.diagnose import Diagnosis, diagnose_local_failure

__all__ = ["Diagnosis", "diagnose_local_failure"]
