"""JSON serialisation of Obligations (format ``cvnl.obligation/1``), rebuilt without any parsing.

Expressions are a DAG: ``{"nodes": [...], "root": k}`` where each node is a list whose first item
is the operator and whose integer arguments index earlier nodes:

    ["sym", "S1.x1"]            a real symbol
    ["num", "p/q"]              an exact rational (also for sympy Floats: their exact binary value)
    ["const", "pi" | "E"]
    ["add", i, j, ...]  ["mul", i, j, ...]  ["pow", base, exponent]
    ["fn", NAME, i]             NAME a function of cvnl_lang.functions that sympy keeps as a function
                                (sin, atan, abs, ...; sqrt is a "pow")
    ["apply", "V_S1", i, j, ...]            a neural function applied to argument nodes
    ["deriv", "V_S1", [i, j, ...], k]       d V_S1(args) / d args[k]  (args are symbol nodes)

Deserialisation builds each sympy node with its constructor (``sp.Symbol``, ``sp.Rational(int,
int)``, ``sp.Add`` ...): no ``sympify``, ``eval`` or sympy parser ever sees the text. Neural
weights are exact float64 lists (JSON floats round-trip exactly). Rationals (box, bounds) are
"p/q" strings read with ``int()``.

Reading checks what the evaluators rely on: distinct variables, each bounded; networks whose
layers chain (``network.check_network``); expressions whose symbols are variables, whose nodes
have their exact lengths and refer to earlier nodes, whose applications name a declared network
with its number of inputs, and whose derivatives are along one of distinct symbol arguments.
Anything else raises SerialisationError.
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import sympy as sp
from sympy.core.function import AppliedUndef

from cvnl_lang import functions
from cvnl_lang.compiler.obligation import Constraint, NeuralFunction, Obligation

from .network import NetworkError, check_network

FORMAT = "cvnl.obligation/1"
_FN_NAMES = functions.sympy_classes()
_FNS = {v: k for k, v in _FN_NAMES.items()}


class SerialisationError(ValueError):
    pass


def frac_text(q) -> str | None:
    if q is None:
        return None
    q = Fraction(q)
    return f"{q.numerator}/{q.denominator}"


def parse_frac(text) -> Fraction | None:
    if text is None:
        return None
    if not isinstance(text, str):
        raise SerialisationError(f"expected a 'p/q' string, got {text!r}")
    p, sep, q = text.partition("/")
    try:
        return Fraction(int(p), int(q) if sep else 1)
    except (ValueError, ZeroDivisionError) as e:
        raise SerialisationError(f"bad rational {text!r}") from e


def expr_to_json(e: sp.Expr) -> dict:
    nodes: list = []
    memo: dict = {}

    def walk(x) -> int:
        if x in memo:
            return memo[x]
        if isinstance(x, sp.Symbol):
            node = ["sym", x.name]
        elif isinstance(x, (sp.Integer, sp.Rational, sp.Float)):
            r = sp.Rational(x) if isinstance(x, sp.Float) else x
            node = ["num", f"{int(r.p)}/{int(r.q)}"]
        elif x is sp.pi or x is sp.E:
            node = ["const", "pi" if x is sp.pi else "E"]
        elif isinstance(x, sp.Add):
            node = ["add", *[walk(a) for a in x.args]]
        elif isinstance(x, sp.Mul):
            node = ["mul", *[walk(a) for a in x.args]]
        elif isinstance(x, sp.Pow):
            node = ["pow", walk(x.base), walk(x.exp)]
        elif type(x) in _FN_NAMES:
            node = ["fn", _FN_NAMES[type(x)], walk(x.args[0])]
        elif isinstance(x, AppliedUndef):
            node = ["apply", type(x).__name__, *[walk(a) for a in x.args]]
        elif isinstance(x, sp.Derivative) and isinstance(x.expr, AppliedUndef) and len(x.variable_count) == 1 \
                and x.variable_count[0][1] == 1 and x.variable_count[0][0] in x.expr.args:
            fn = x.expr
            node = ["deriv", type(fn).__name__, [walk(a) for a in fn.args], list(fn.args).index(x.variable_count[0][0])]
        else:
            raise SerialisationError(f"cannot serialise {type(x).__name__}: {x}")
        nodes.append(node)
        memo[x] = len(nodes) - 1
        return memo[x]

    root = walk(e)
    return {"nodes": nodes, "root": root}


def expr_from_json(d: dict, variables=None, arities: dict | None = None) -> sp.Expr:
    """Rebuild an expression. ``variables`` (names), when given, are the only symbols it may use;
    ``arities`` (network name -> number of inputs), when given, the only networks it may apply,
    each to exactly that many arguments. A node of the wrong length, a reference that is not an
    earlier node, or a "deriv" whose arguments are not distinct symbols or whose index is not one
    of them is rejected: such a tree has no meaning the evaluators could give it."""
    try:
        nodes, root = d["nodes"], d["root"]
        if not isinstance(nodes, list):
            raise SerialisationError("expression nodes must be a list")
        built: list = []
        for node in nodes:
            built.append(_node(node, built, variables, arities))
        return built[_index(root, len(built))]
    except (KeyError, IndexError, TypeError) as e:
        raise SerialisationError(f"malformed expression: {e}") from e


_ARITY = {"sym": 2, "num": 2, "const": 2, "pow": 3, "fn": 3, "deriv": 4}


def _node(node, built: list, variables, arities) -> sp.Expr:
    if not isinstance(node, list) or not node or not isinstance(node[0], str):
        raise SerialisationError(f"bad expression node {node!r}")
    op = node[0]
    if op in _ARITY and len(node) != _ARITY[op]:
        raise SerialisationError(f"{op!r} node of length {len(node)}, expected {_ARITY[op]}")
    ref = lambda k: built[_index(k, len(built))]  # noqa: E731
    if op == "sym":
        if not isinstance(node[1], str) or (variables is not None and node[1] not in variables):
            raise SerialisationError(f"symbol {node[1]!r} is not a variable of the obligation")
        return sp.Symbol(node[1], real=True)
    if op == "num":
        q = parse_frac(node[1])
        return sp.Rational(q.numerator, q.denominator)
    if op == "const":
        return {"pi": sp.pi, "E": sp.E}[node[1]]
    if op in ("add", "mul"):
        if len(node) < 2:
            raise SerialisationError(f"{op!r} node without arguments")
        return (sp.Add if op == "add" else sp.Mul)(*[ref(k) for k in node[1:]])
    if op == "pow":
        return sp.Pow(ref(node[1]), ref(node[2]))
    if op == "fn":
        return _FNS[node[1]](ref(node[2]))
    if op == "apply":
        args = [ref(k) for k in node[2:]]
        return sp.Function(_network(node[1], len(args), arities))(*args)
    if op == "deriv":
        if not isinstance(node[2], list):
            raise SerialisationError("'deriv' arguments must be a list of node references")
        args = [ref(k) for k in node[2]]
        if not all(isinstance(a, sp.Symbol) for a in args) or len(set(args)) != len(args):
            raise SerialisationError("'deriv' arguments must be distinct symbols")
        k = _index(node[3], len(args))
        return sp.Derivative(sp.Function(_network(node[1], len(args), arities))(*args), args[k])
    raise SerialisationError(f"unknown expression node {op!r}")


def _network(name, n_args: int, arities) -> str:
    name = _name(name)
    if arities is not None:
        if name not in arities:
            raise SerialisationError(f"function {name} is not declared")
        if arities[name] != n_args:
            raise SerialisationError(f"function {name} takes {arities[name]} arguments, applied to {n_args}")
    return name


def _index(k, n) -> int:
    if not isinstance(k, int) or isinstance(k, bool) or not 0 <= k < n:
        raise SerialisationError(f"bad node reference {k!r}")
    return k


def _name(s) -> str:
    if not isinstance(s, str) or not s.replace("_", "").replace(".", "").isalnum():
        raise SerialisationError(f"bad function name {s!r}")
    return s


def serialize_obligation(ob: Obligation) -> dict:
    return {
        "format": FORMAT,
        "id": ob.id, "kind": ob.kind,
        "variables": [v.name for v in ob.variables],
        "box": {v.name: [frac_text(ob.box[v][0]), frac_text(ob.box[v][1])] for v in ob.variables},
        "region": [{"expr": expr_to_json(c.expr), "lo": frac_text(c.lo), "hi": frac_text(c.hi)} for c in ob.region],
        "goal": expr_to_json(ob.goal),
        "bound": frac_text(ob.bound),
        "functions": {name: {"inputs": [s.name for s in nf.inputs], "activation": nf.activation,
                             "layers": [{"W": np.asarray(W, dtype=np.float64).tolist(),
                                         "b": np.asarray(b, dtype=np.float64).reshape(-1).tolist()}
                                        for W, b in nf.layers]}
                      for name, nf in ob.functions.items()},
    }


def deserialize_obligation(d: dict) -> Obligation:
    try:
        if d.get("format") != FORMAT:
            raise SerialisationError(f"not a {FORMAT} obligation")
        names = d["variables"]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
            raise SerialisationError("variables must be distinct names")
        syms = {name: sp.Symbol(name, real=True) for name in names}
        variables = tuple(syms[n] for n in names)
        box = {syms[n]: (parse_frac(d["box"][n][0]), parse_frac(d["box"][n][1])) for n in names}
        if set(d["box"]) != set(names) or any(lo is None or hi is None for lo, hi in box.values()):
            raise SerialisationError("the box must bound exactly the variables, on both sides")
        functions = {}
        for name, f in d.get("functions", {}).items():
            layers = tuple((np.array(L["W"], dtype=np.float64), np.array(L["b"], dtype=np.float64))
                           for L in f["layers"])
            nf = NeuralFunction(_name(name), tuple(sp.Symbol(str(s), real=True) for s in f["inputs"]),
                                layers, str(f.get("activation", "tanh")))
            try:
                check_network(nf, evaluable=False)
            except NetworkError as e:
                raise SerialisationError(str(e)) from e
            functions[name] = nf
        arities = {name: len(nf.inputs) for name, nf in functions.items()}
        read = lambda e: expr_from_json(e, set(names), arities)  # noqa: E731
        region = tuple(Constraint(read(c["expr"]), parse_frac(c.get("lo")), parse_frac(c.get("hi")))
                       for c in d["region"])
        return Obligation(id=str(d["id"]), kind=str(d["kind"]), variables=variables, box=box, region=region,
                          goal=read(d["goal"]), bound=parse_frac(d.get("bound")), functions=functions)
    except (KeyError, TypeError, ValueError, IndexError) as e:
        if isinstance(e, SerialisationError):
            raise
        raise SerialisationError(f"malformed obligation: {e}") from e
