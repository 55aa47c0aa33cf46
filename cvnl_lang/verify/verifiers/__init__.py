"""Verifiers the steps decide obligations with (the built-in branch and bound, dReal, the numeric
estimator), behind the contract in ``verify/contract.py``."""
