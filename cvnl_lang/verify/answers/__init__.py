"""Answers: every obligation the steps decide, memoised by content, cached on disk, shared between
twins, and recorded as the provenance of each step.

``entry`` (``Entry``, ``obligation_key``), ``store`` (memo, cache, twins via ``twins``),
``provenance`` (recordings), ``schedule`` (verifier calls, batches, threads, progress) and the
``ledger`` facade the steps use, which composes the three."""
