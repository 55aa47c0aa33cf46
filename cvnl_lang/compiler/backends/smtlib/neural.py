"""define-fun macros for an MLP V(x) = W_L h_{L-1} + b_L, h_k = act(W_k h_{k-1} + b_k), and its gradient.

Every neuron is a macro *with the network inputs as arguments* (``(define-fun V_S1.h1_3 ((in0 Real) (in1 Real))
Real ...)``): solvers share it without introducing a new variable. (A 0-ary define-fun or a let would become a
delta-relaxed equality in dReal.) The gradient is the chain rule written out with sech^2 = 1 - tanh^2:
  d_{1,i,m} = (1 - h_{1,i}^2) W_1[i, m],   d_{k,i,m} = (1 - h_{k,i}^2) sum_j W_k[i, j] d_{k-1,j,m},
  dV/dx_m = sum_j W_L[0, j] d_{L-1,j,m}.
Weights print as the exact decimal of their float64 value; exact zero weights are left out (exactly).
"""
from __future__ import annotations

from cvnl_lang.compiler.backends.smtlib.numerals import float_literal
from cvnl_lang.compiler.backends.smtlib.printer import Printer, grad_macro, symbol_name


def _lin(terms: list[tuple[float, str]], bias: float | None) -> str:
    parts = [] if bias is None or bias == 0.0 else [float_literal(float(bias))]
    for w, t in terms:
        if w == 0.0:
            continue
        parts.append(t if w == 1.0 else f"(* {float_literal(float(w))} {t})")
    if not parts:
        return "0.0"
    return parts[0] if len(parts) == 1 else "(+ " + " ".join(parts) + ")"


# A run emits hundreds of files over the same few networks, and printing a net and its gradient
# exactly costs far more than writing a file, so the text is kept per (network contents,
# dialect). Bounded: a long-lived process that prints many networks drops the oldest.
_MEMO: dict[tuple, tuple[list[str], frozenset[str]]] = {}
_MEMO_LIMIT = 256


def _memo_key(nf, printer: Printer, with_gradient: bool) -> tuple:
    return (nf.name, len(nf.inputs), nf.digest(), printer.dialect.name, with_gradient)


def neural_macros(nf, printer: Printer, with_gradient: bool = True) -> list[str]:
    key = _memo_key(nf, printer, with_gradient)
    hit = _MEMO.get(key)
    if hit is None:
        fresh = Printer(printer.dialect, printer.functions)  # records exactly what these macros use
        lines = _neural_macros(nf, fresh, with_gradient)
        hit = (lines, frozenset(fresh.used))
        if len(_MEMO) >= _MEMO_LIMIT:
            _MEMO.pop(next(iter(_MEMO)))
        _MEMO[key] = hit
    printer.used |= hit[1]  # the elementary functions the macros call, as a fresh print would record
    return list(hit[0])


def _neural_macros(nf, printer: Printer, with_gradient: bool) -> list[str]:
    n_in = len(nf.inputs)
    params = " ".join(f"(in{m} Real)" for m in range(n_in))
    args = " ".join(f"in{m}" for m in range(n_in))
    name = nf.name
    hidden, (W_out, b_out) = nf.layers[:-1], nf.layers[-1]
    out: list[str] = [f"; neural function {name}: {n_in} inputs, hidden widths "
                      f"{[int(W.shape[0]) for W, _ in hidden]}, activation {nf.activation}"]

    def h(k, i):
        return symbol_name(f"{name}.h{k}_{i}")

    def d(k, i, m):
        return symbol_name(f"{name}.d{k}_{i}_{m}")

    def call(macro):
        return f"({macro} {args})"

    prev = [f"in{m}" for m in range(n_in)]
    for k, (W, b) in enumerate(hidden, start=1):
        for i in range(W.shape[0]):
            pre = _lin([(float(W[i, j]), prev[j]) for j in range(W.shape[1])], float(b[i]))
            out.append(f"(define-fun {h(k, i)} ({params}) Real {printer.call(nf.activation, pre)})")
        prev = [call(h(k, i)) for i in range(W.shape[0])]
    out.append(f"(define-fun {symbol_name(name)} ({params}) Real "
               f"{_lin([(float(W_out[0, j]), prev[j]) for j in range(W_out.shape[1])], float(b_out[0]))})")
    if not with_gradient:
        return out
    if not hidden:  # a linear V: constant gradient
        for m in range(n_in):
            out.append(f"(define-fun {symbol_name(grad_macro(name, m))} ({params}) Real "
                       f"{float_literal(float(W_out[0, m]))})")
        return out
    for k, (W, _) in enumerate(hidden, start=1):
        for i in range(W.shape[0]):
            hi = call(h(k, i))
            sech2 = f"(- 1.0 (* {hi} {hi}))"
            for m in range(n_in):
                if k == 1:
                    inner = float_literal(float(W[i, m]))
                else:
                    inner = _lin([(float(W[i, j]), call(d(k - 1, j, m))) for j in range(W.shape[1])], None)
                out.append(f"(define-fun {d(k, i, m)} ({params}) Real (* {sech2} {inner}))")
    L = len(hidden)
    for m in range(n_in):
        out.append(f"(define-fun {symbol_name(grad_macro(name, m))} ({params}) Real "
                   f"{_lin([(float(W_out[0, j]), call(d(L, j, m))) for j in range(W_out.shape[1])], None)})")
    return out
