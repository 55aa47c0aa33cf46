"""Checks of the network terms the re-check evaluates: the networks, their applications and
their derivatives.

A network the arb evaluators read must be a tanh MLP whose layers chain: W_0 has one column per
declared input, every W_k is 2-D with as many columns as W_(k-1) has rows, every b_k holds W_k's
row count of numbers, the last layer has one row, and every weight is a finite number that
float64 holds exactly.
Anything else would be read by slicing and broadcasting that silently drop or reuse numbers, so
it is rejected, as is a derivative the evaluators could only misread (see ``partial_position``).
"""
from __future__ import annotations

import numpy as np
import sympy as sp
from sympy.core.function import AppliedUndef


class NetworkError(ValueError):
    """A network term (network, application or derivative) the evaluators cannot give a meaning to."""


def check_network(nf, arity: int | None = None, evaluable: bool = True) -> None:
    """Raise NetworkError unless ``nf`` is a well-formed MLP (taking ``arity`` arguments); with
    ``evaluable``, also one these evaluators can evaluate (tanh)."""
    name = getattr(nf, "name", "?")
    if evaluable and getattr(nf, "activation", None) != "tanh":
        raise NetworkError(f"network {name}: activation {getattr(nf, 'activation', None)!r} is not supported")
    layers = getattr(nf, "layers", None)
    if not isinstance(layers, (list, tuple)) or not layers:
        raise NetworkError(f"network {name} has no layers")
    width = len(nf.inputs)
    if arity is not None and arity != width:
        raise NetworkError(f"network {name} takes {width} arguments, applied to {arity}")
    for k, layer in enumerate(layers):
        if not isinstance(layer, (list, tuple)) or len(layer) != 2:
            raise NetworkError(f"network {name}: layer {k} is not a (W, b) pair")
        W, b = (np.asarray(a) for a in layer)
        if W.ndim != 2 or W.shape[1] != width or W.shape[0] < 1:
            raise NetworkError(f"network {name}: layer {k} has weights of shape {W.shape}, "
                               f"expected (rows, {width})")
        if b.ndim > 2 or b.size != W.shape[0] or (b.ndim == 2 and 1 not in b.shape):
            raise NetworkError(f"network {name}: layer {k} has a bias of shape {b.shape}, expected ({W.shape[0]},)")
        if not (_exact_floats(W) and _exact_floats(b)):
            raise NetworkError(f"network {name}: layer {k} holds weights that are not finite float64 numbers")
        width = W.shape[0]
    if width != 1:
        raise NetworkError(f"network {name} has {width} outputs, expected 1")


def _exact_floats(a: np.ndarray) -> bool:
    """Every entry is a finite number that float64 holds exactly (the evaluators read them as such)."""
    if np.issubdtype(a.dtype, np.floating):
        return a.dtype.itemsize <= 8 and bool(np.isfinite(a).all())
    if np.issubdtype(a.dtype, np.integer):
        return bool((np.abs(a.astype(object)) <= 2 ** 53).all()) if a.size else True
    return False


def bound_network(app, functions: dict):
    """The checked network an application ``V(a_1, ..., a_k)`` refers to (NetworkError if the name is
    not bound or the network is malformed or takes another number of arguments)."""
    name = type(app).__name__
    nf = functions.get(name)
    if nf is None:
        raise NetworkError(f"function {name} has no bound weights")
    check_network(nf, len(app.args))
    return nf


def partial_position(d):
    """(application, k) for ``Derivative(V(x_1, ..., x_m), x_k)``: a first derivative of an applied
    network with distinct plain-symbol arguments, along exactly one of them. Any other derivative
    (repeated or non-symbol arguments, a variable that is not an argument, higher order) has no
    meaning the evaluators could give it: NetworkError."""
    app = d.expr
    if not isinstance(app, AppliedUndef) or len(d.variable_count) != 1 or d.variable_count[0][1] != 1:
        raise NetworkError(f"only first partial derivatives of a network are supported: {d}")
    args = tuple(app.args)
    if not all(isinstance(a, sp.Symbol) for a in args) or len(set(args)) != len(args):
        raise NetworkError(f"derivative of {app} needs distinct plain-symbol arguments")
    wrt = d.variable_count[0][0]
    if wrt not in args:
        raise NetworkError(f"derivative of {app} along {wrt}, which is not one of its arguments")
    return app, args.index(wrt)
