"""The verification pipeline: the paper's Section IV-B steps, done soundly (see engine.py)."""
