"""`lyapunov KIND [for S[1], ...] { ... }` -> LyapunovIR, with the fit checks (E301-E308).

Kinds: quadratic (Q), neural (architecture, Zubov, training), polynomial (an explicit V, e.g. an
SOS result, expanded exactly into terms), weights (pre-trained network files), sos (options).
"""
from __future__ import annotations

from fractions import Fraction
from pathlib import Path

from cvnl_lang.compiler import ir
from cvnl_lang.syntax import nodes
from cvnl_lang.syntax.unparse import expr as expr_text
from cvnl_lang.semantics import settings as S
from cvnl_lang.semantics.expressions import EvalError, Scope, resolve_lvalue, evaluate
from cvnl_lang.semantics.polynomial import NotPolynomial, expand
from cvnl_lang.semantics.values import fraction_text, value_text
from cvnl_lang.semantics.weight_checks import weight_shapes_problem, weight_values_problem

KINDS = ("quadratic", "neural", "polynomial", "weights", "sos")
ACTIVATIONS = ("tanh", "sigmoid")
PSI_FORMS = {"alpha * (1 + W) * norm2(x)": "alpha_one_plus_W", "alpha * norm2(x)": "alpha"}
PRESETS = {
    # the paper's settings (Section IV): 2x30 tanh, 300,000 collocation points, 3,000 data points
    "paper": {"hidden": [30, 30], "activation": "tanh", "alpha": "0.1", "psi": "alpha * (1 + W) * norm2(x)",
              "training": {"collocation": 300000, "data": 3000, "epochs": 20, "lr": "1e-3", "batch": 32,
                           "seed": 0}},
    # a quick run for trying a model out: same net, a small fraction of the training budget
    "fast": {"hidden": [30, 30], "activation": "tanh", "alpha": "0.1", "psi": "alpha * (1 + W) * norm2(x)",
             "training": {"collocation": 20000, "data": 500, "epochs": 5, "lr": "1e-3", "batch": 64, "seed": 0}},
}
TRAINING_INTS = {"collocation": 1, "data": 0, "epochs": 1, "batch": 1, "seed": 0, "restarts": 1}
TRAINING_NUMBERS = ("lr", "horizon", "data_weight")
MAX_COUPLING_ROUNDS = 20


def lower_lyapunov(spec: nodes.Lyapunov, scope: Scope, subsystems: dict[str, ir.SubsystemIR],
                   model_dir: Path) -> list[ir.LyapunovIR]:
    if spec.kind not in KINDS:
        raise scope.error("E310", f"unknown Lyapunov kind `{spec.kind}`", spec.span,
                          hint=f"kinds: {', '.join(KINDS)}")
    names: list[str] = []
    for t in spec.targets:
        n = resolve_lvalue(t, scope)
        if n not in subsystems:
            from cvnl_lang.diagnostics import did_you_mean
            raise scope.error("E101", f"unknown subsystem `{n}`", t.span,
                              hint=did_you_mean(n, subsystems, "subsystems"))
        if n in names:
            raise scope.error("E102", f"`{n}` is listed twice", t.span)
        names.append(n)
    targets = [n for n in subsystems if n in names] if names else list(subsystems)  # declaration order
    handler = {"quadratic": _quadratic, "neural": _neural, "polynomial": _polynomial,
               "weights": _weights, "sos": _sos}[spec.kind]
    return handler(spec, scope, [subsystems[n] for n in targets], model_dir)


def _quadratic(spec, scope, subs, model_dir):
    es = S.entries(spec.settings, scope, {"Q": "value"}, "lyapunov quadratic")
    q = es.get("Q")
    if q is None:   # P_i is then chosen for the network (compiler/passes/network_p.py)
        return [ir.LyapunovIR("quadratic", tuple(s.name for s in subs), {}, spec.span)]
    if isinstance(q.value, nodes.Name) and q.value.id == "identity":
        return [ir.LyapunovIR("quadratic", tuple(s.name for s in subs), {"Q": "identity"}, spec.span)]
    rows = S.matrix(q, scope)
    n = len(rows)
    if any(len(r) != n for r in rows):
        raise scope.error("E301", f"Q must be square, got rows of lengths {[len(r) for r in rows]}", q.value.span)
    for s in subs:
        if s.dim != n:
            scope.error("E301", f"Q is {n}x{n} but subsystem {s.name} has {s.dim} states", q.value.span)
    problem = _not_positive_definite([[c.value for c in r] for r in rows])
    if problem:
        raise scope.error("E302", f"Q is not symmetric positive definite: {problem}", q.value.span)
    text = [[value_text(c) for c in r] for r in rows]
    return [ir.LyapunovIR("quadratic", tuple(s.name for s in subs), {"Q": text}, spec.span)]


def _not_positive_definite(m: list[list[Fraction]]) -> str | None:
    """Exact test (Gaussian elimination: all pivots > 0 iff positive definite)."""
    n = len(m)
    for i in range(n):
        for j in range(i):
            if m[i][j] != m[j][i]:
                return f"entries [{i + 1}][{j + 1}] and [{j + 1}][{i + 1}] differ"
    a = [row[:] for row in m]
    for k in range(n):
        if a[k][k] <= 0:
            return f"pivot {k + 1} is {fraction_text(a[k][k])} (<= 0)"
        for i in range(k + 1, n):
            f = a[i][k] / a[k][k]
            for j in range(k, n):
                a[i][j] -= f * a[k][j]
    return None


def _neural(spec, scope, subs, model_dir):
    es = S.entries(spec.settings, scope, {"hidden": "value", "activation": "value", "zubov": "block",
                                          "training": "block", "preset": "value", "coupling_rounds": "value"},
                   "lyapunov neural")
    preset = S.name(es["preset"], scope, tuple(PRESETS)) if "preset" in es else None
    base = PRESETS[preset or "paper"]
    out = {"hidden": S.int_list(es["hidden"], scope) if "hidden" in es else list(base["hidden"]),
           "activation": S.name(es["activation"], scope, ACTIVATIONS) if "activation" in es else base["activation"]}
    alpha, psi = base["alpha"], base["psi"]
    if "zubov" in es:
        zs = S.entries(es["zubov"].block, scope, {"alpha": "value", "psi": "value", "faces": "value"}, "zubov")
        if "faces" in zs:   # the face term of the training's integrand (presets.py: face_barrier)
            e = zs["faces"]
            if isinstance(e.value, nodes.Name) and e.value.id in ("auto", "off"):
                out_faces = {"auto": "auto", "off": "0"}[e.value.id]
            else:   # a weight: the script reads it with float()
                try:
                    out_faces = repr(float(Fraction(S.number(e, scope, nonneg=True))))
                except EvalError:
                    out_faces = "auto"
        if "alpha" in zs:
            alpha = S.number(zs["alpha"], scope, positive=True)
        if "psi" in zs:
            psi = expr_text(zs["psi"].value) if not isinstance(zs["psi"].value, nodes.String) else "?"
            if psi not in PSI_FORMS:
                raise scope.error("E305", f"unsupported Zubov psi `{psi}`", zs["psi"].value.span,
                                  hint="psi = alpha * (1 + W) * norm2(x)  or  psi = alpha * norm2(x)")
    out["zubov"] = {"alpha": alpha, "psi": psi, "psi_kind": PSI_FORMS[psi]}
    if "zubov" in es and "faces" in zs:
        out["zubov"]["faces"] = out_faces
    training = dict(base["training"])
    if "training" in es:
        allowed = {k: "value" for k in (*TRAINING_INTS, *TRAINING_NUMBERS)}
        for k, e in S.entries(es["training"].block, scope, allowed, "training").items():
            try:
                if k in TRAINING_INTS:
                    training[k] = S.integer(e, scope, minimum=TRAINING_INTS[k])
                else:
                    training[k] = S.number(e, scope, positive=True)
            except EvalError:
                continue
    out["training"] = training
    if preset:
        out["preset"] = preset
    if "coupling_rounds" in es:  # read by `cvnlc run` (train/coupled.py); not a training setting of round 0
        try:
            rounds = S.integer(es["coupling_rounds"], scope, minimum=0)
            if rounds > MAX_COUPLING_ROUNDS:
                raise scope.error("E305", f"`coupling_rounds` must be at most {MAX_COUPLING_ROUNDS}",
                                  es["coupling_rounds"].value.span,
                                  hint="the rounds stop by themselves once the area grows by less than 1%")
            out["coupling_rounds"] = rounds
        except EvalError:
            pass
    return [ir.LyapunovIR("neural", tuple(s.name for s in subs), out, spec.span)]


def _polynomial(spec, scope, subs, model_dir):
    es = S.entries(spec.settings, scope, {"V": "value"}, "lyapunov polynomial")
    if "V" not in es:
        raise scope.error("E305", "a polynomial candidate needs `V = ...`", spec.span)
    ve = es["V"].value
    terms, variables = {}, {}
    for s in subs:
        sc = scope.child(states={st: s.name for st in s.state_names})
        v = evaluate(ve, sc)
        if isinstance(v, nodes.String) or not hasattr(v, "expr"):
            raise scope.error("E308", "V must be a polynomial expression", ve.span)
        try:
            poly = expand(v.expr, [ir.Var(s.name, st) for st in s.state_names])
        except NotPolynomial as why:
            raise scope.error("E308", f"V is not a polynomial in the states of {s.name}: {why}", ve.span) from None
        const = poly.get(tuple(0 for _ in s.state_names), Fraction(0))
        if const != 0:
            raise scope.error("E308", f"V(0) must be 0, but V has the constant term {fraction_text(const)}",
                              ve.span)
        if not poly:
            raise scope.error("E308", "V is identically zero", ve.span)
        ordered = sorted(poly.items(), key=lambda kv: (sum(kv[0]), tuple(-e for e in kv[0])))
        terms[s.name] = [[fraction_text(c), list(exps)] for exps, c in ordered]
        variables[s.name] = list(s.state_names)
    return [ir.LyapunovIR("polynomial", tuple(s.name for s in subs),
                          {"terms": terms, "variables": variables}, spec.span)]


def _weights(spec, scope, subs, model_dir):
    es = S.entries(spec.settings, scope, {"path": "value", "format": "value", "hidden": "value",
                                          "activation": "value"}, "lyapunov weights")
    if "path" not in es:
        raise scope.error("E305", 'weights need `path = "..."` (a .pt or .npz file or a directory; '
                          '{name} stands for the subsystem name)', spec.span)
    raw = S.string(es["path"], scope)
    fmt = S.name(es["format"], scope, ("pt", "npz", "dir")) if "format" in es else None
    hidden = S.int_list(es["hidden"], scope) if "hidden" in es else None
    activation = S.name(es["activation"], scope, ACTIVATIONS) if "activation" in es else "tanh"
    out = []
    per_subsystem = "{name}" in raw
    groups = [[s] for s in subs] if per_subsystem else [subs]
    for group in groups:
        rel = raw.replace("{name}", group[0].name)
        path = (model_dir / rel).resolve()
        f = fmt or ("dir" if path.is_dir() else path.suffix.lstrip(".").lower())
        span = es["path"].value.span
        if not path.exists():
            scope.error("E303", f"weights file not found: {rel}", span, notes=(f"looked for {path}",))
            continue
        if f not in ("pt", "npz", "dir"):
            scope.error("E303", f"cannot tell the format of {rel}", span, hint="add format = pt | npz | dir")
            continue
        for s in group:
            problem = weight_shapes_problem(path, f, s.dim, hidden)
            if problem:
                scope.error("E303", f"weights {rel} do not fit subsystem {s.name}: {problem}", span)
        not_finite = weight_values_problem(path, f)
        if not_finite:
            scope.error("E303", f"weights {rel} are not all finite numbers: {not_finite}", span)
        settings = {"path": str(path), "format": f, "activation": activation}
        if hidden is not None:
            settings["hidden"] = hidden
        out.append(ir.LyapunovIR("weights", tuple(s.name for s in group), settings, spec.span))
    return out


def _sos(spec, scope, subs, model_dir):
    es = S.entries(spec.settings, scope, None, "lyapunov sos")
    out = {}
    for k, e in es.items():
        try:
            if k in ("degree", "multiplier_degree"):
                if not isinstance(e, nodes.SettingValue):
                    raise scope.error("E305", f"`{k}` must be an integer", e.span)
                n = S.integer(e, scope, minimum=1)
                if k == "degree" and n % 2:
                    raise scope.error("E305", "an SOS Lyapunov degree must be even", e.value.span)
                out[k] = n
            else:
                out[k] = S.generic(e, scope)
        except EvalError:
            continue
    out.setdefault("degree", 6)  # defaults as in the SOS contract example; an explicit value wins
    out.setdefault("multiplier_degree", 4)
    return [ir.LyapunovIR("sos", tuple(s.name for s in subs), out, spec.span)]
