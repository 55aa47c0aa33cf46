"""Independent re-check of built-in certificates with python-flint arb ball arithmetic, and the
JSON serialisation of obligations that ``cvnlc recheck`` reads."""
from .recheck import recheck_certificate
from .serialize import SerialisationError, deserialize_obligation, serialize_obligation

__all__ = ["recheck_certificate", "serialize_obligation", "deserialize_obligation", "SerialisationError"]
