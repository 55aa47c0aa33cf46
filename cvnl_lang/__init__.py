"""cvnl: certify regions of attraction of interconnected nonlinear systems with compositionally
verified vector Lyapunov functions (Liu, Meng, Fitzsimmons, Zhou, ACC 2024).

The public Python API grows with the passes; see each subpackage."""
__version__ = "0.1.0"


def load_model(path):
    """Parse, check and lower a .net file to a SystemIR (raises ModelError with every diagnostic)."""
    from cvnl_lang.semantics import load_model as _load
    return _load(path)


def check_model(path):
    """(SystemIR | None, diagnostics) for a .net file."""
    from cvnl_lang.semantics import check_model as _check
    return _check(path)


__all__ = ["__version__", "load_model", "check_model"]
