"""Answers: every obligation the steps decide, memoised by content, cached on disk, shared between
twins, and recorded as the provenance of each step."""
