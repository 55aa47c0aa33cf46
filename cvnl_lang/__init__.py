"""cvnl: certify regions of attraction of interconnected nonlinear systems with compositionally
verified vector Lyapunov functions (Liu, Meng, Fitzsimmons, Zhou, ACC 2024).

The public Python API grows with the passes; see each subpackage."""
__version__ = "0.1.0"
__all__ = ["__version__"]
