"""casadi Functions of a derived model, for numeric evaluation, simulation and generated code.

``casadi_functions(ir, der)`` returns a dict of ``casadi.Function``:
  f_<S>(x_S)                    the isolated vector field of subsystem S (column, declared state order)
  jac_f_<S>(x_S)                its Jacobian
  G_<T>_<S>(x_T, x_S)           the coupling T <- S (n_T rows)
  jac_G_<T>_<S>(x_T, x_S)       its Jacobian with respect to (x_T, x_S)
  network(x)                    the whole vector field, states in IR order (subsystems, then declared states)
The casadi expressions are built from the sympy ones node by node (exact rationals become their float64 value);
Jacobians are casadi's own automatic differentiation, so comparing them with the sympy Jacobians checks both.
``write_casadi_functions`` saves them under ``cvnlc compile``'s DIR/casadi/<name>.casadi, for users who simulate,
optimise or generate code from the model in casadi (``casadi.Function.load``). Numeric use only: nothing
certified rests on them.
"""
from __future__ import annotations

import casadi as ca
import sympy as sp

from cvnl_lang import functions
from cvnl_lang.compiler.ir import SystemIR

_UNARY = {cls: getattr(ca, functions.get(name).casadi) for cls, name in functions.sympy_classes().items()}
_SQRT = getattr(ca, functions.get("sqrt").casadi)  # sympy writes sqrt(x) as x**(1/2)


def sympy_to_casadi(e: sp.Expr, env: dict[sp.Symbol, ca.SX]) -> ca.SX:
    """Translate a sympy expression over the symbols of ``env`` into a casadi SX expression."""
    if isinstance(e, sp.Symbol):
        return env[e]
    if isinstance(e, sp.Number):  # exact rationals become their nearest float64 (numeric use only)
        return ca.SX(float(e))
    if isinstance(e, sp.Add):
        out = ca.SX(0)
        for a in e.args:
            out = out + sympy_to_casadi(a, env)
        return out
    if isinstance(e, sp.Mul):
        out = ca.SX(1)
        for a in e.args:
            out = out * sympy_to_casadi(a, env)
        return out
    if isinstance(e, sp.Pow):
        base = sympy_to_casadi(e.base, env)
        ex = e.exp
        if isinstance(ex, sp.Integer):
            return ca.constpow(base, int(ex))
        if ex == sp.Rational(1, 2):
            return _SQRT(base)
        return ca.power(base, sympy_to_casadi(ex, env))
    if isinstance(e, sp.Function) and e.func in _UNARY:
        return _UNARY[e.func](sympy_to_casadi(e.args[0], env))
    raise TypeError(f"cannot translate {type(e).__name__} to casadi: {e}")


def _matrix(m: sp.Matrix, env) -> ca.SX:
    rows = [ca.horzcat(*[sympy_to_casadi(m[i, j], env) for j in range(m.cols)]) for i in range(m.rows)]
    return ca.vertcat(*rows)


def casadi_functions(ir: SystemIR, derivation) -> dict[str, ca.Function]:
    out: dict[str, ca.Function] = {}
    xs: dict[str, ca.SX] = {}
    env: dict[sp.Symbol, ca.SX] = {}
    for name, sd in derivation.subsystems.items():
        x = ca.SX.sym(f"x_{name}", len(sd.symbols))
        xs[name] = x
        for k, s in enumerate(sd.symbols):
            env[s] = x[k]
    fields: dict[str, ca.SX] = {}
    for name, sd in derivation.subsystems.items():
        f = _matrix(sd.f, env)
        fields[name] = f
        out[f"f_{name}"] = ca.Function(f"f_{name}", [xs[name]], [f], [f"x_{name}"], ["f"])
        out[f"jac_f_{name}"] = ca.Function(f"jac_f_{name}", [xs[name]], [ca.jacobian(f, xs[name])],
                                           [f"x_{name}"], ["J"])
    total = {name: fields[name] for name in fields}
    for (t, s), cd in sorted(derivation.couplings.items()):
        G = _matrix(cd.G, env)
        args = [xs[t], xs[s]]
        out[f"G_{t}_{s}"] = ca.Function(f"G_{t}_{s}", args, [G], [f"x_{t}", f"x_{s}"], ["G"])
        out[f"jac_G_{t}_{s}"] = ca.Function(f"jac_G_{t}_{s}", args, [ca.jacobian(G, ca.vertcat(*args))],
                                            [f"x_{t}", f"x_{s}"], ["J"])
        total[t] = total[t] + G
    order = [s.name for s in ir.subsystems]
    x_all = ca.vertcat(*[xs[n] for n in order])
    out["network"] = ca.Function("network", [x_all], [ca.vertcat(*[total[n] for n in order])], ["x"], ["f"])
    return out


def write_casadi_functions(ir: SystemIR, derivation, out_dir) -> list:
    """Save every function of ``casadi_functions`` as ``out_dir/<name>.casadi`` (each file written to a
    temporary name in the same folder, then renamed: no half-written file is left)."""
    import os
    from pathlib import Path

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fn in casadi_functions(ir, derivation).items():
        target = out / f"{name}.casadi"
        tmp = out / f".{name}.casadi.tmp"
        fn.save(str(tmp))
        os.replace(tmp, target)
        paths.append(target)
    return paths
