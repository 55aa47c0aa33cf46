"""`verify { ... }` -> StrategyIR, step prerequisites (E304, E306) and fixed levels (E307)."""
from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

from cvnl_lang.compiler import ir
from cvnl_lang.diagnostics import Span
from cvnl_lang.syntax import nodes
from cvnl_lang.semantics import settings as S
from cvnl_lang.semantics.expressions import EvalError, Scope, resolve_lvalue, _suggest

SOLVERS = ("builtin", "dreal", "z3", "cvc5")
LEVEL_SEARCH = ("uniform", "per_subsystem", "both")
LOCAL_GAINS = ("paper", "weighted", "both")   # Step 1's gain bounds (verify/run/engine.py)
# which certificate: the paper's product form, the network form (verify/steps/network.py), or the
# paper's with the network form where its Step 1 fails
CERTIFICATE_FORMS = ("auto", "paper", "network")
# a fault-on model (`system = fault_on`) is the dynamics while a fault lasts: its origin (the
# operating point) need not be an equilibrium, and it is only read as a post-fault model's `faults`
SYSTEM_ROLES = ("normal", "fault_on")
# how a fault's critical clearing time is bounded (verify/steps/fault.py): a validated enclosure of
# its trajectory, the comparison bound of V' along it, or the larger of both
CCT_METHODS = ("enclosure", "comparison", "both")
REACH_KINDS = ("quadratic", "neural", "polynomial", "sos", "weights")
OPTION_KEYS = {  # key -> reader; all land in StrategyIR.options
    "timeout": "number", "max_iterations": "int", "level_search": "name", "tolerance": "number",
    "scale_step": "number", "jobs": "int", "solver_options": "block", "local_gains": "local_gains",
    "certificate": "certificate", "system": "system", "cct_bound": "cct_bound",
}
KEYS = {"solver": "value", "margin": "value", "delta": "value", "steps": "value", "levels": "any", "faults": "value",
        **{k: ("block" if v == "block" else "value") for k, v in OPTION_KEYS.items()}}


def _int_or_text(t: str):
    """Whole numbers as written stay ints in options (timeout = 600 -> 600), others exact text."""
    return int(t) if t.lstrip("-").isdigit() else t


def _step_text(v, scope: Scope) -> tuple[str, Span | None]:
    if isinstance(v, nodes.Name) and v.id == "local":
        return "local", v.span
    if isinstance(v, nodes.Call) and v.fn == "reach" and len(v.args) == 1 and isinstance(v.args[0], nodes.Name):
        kind = v.args[0].id
        if kind not in REACH_KINDS:
            raise scope.error("E306", f"unknown reach kind `{kind}`", v.args[0].span,
                              hint=_suggest(kind, REACH_KINDS) or f"kinds: {', '.join(REACH_KINDS)}")
        return f"reach({kind})", v.span
    raise scope.error("E306", "unknown step", getattr(v, "span", None),
                      hint="steps: local, reach(quadratic), reach(neural), reach(polynomial), reach(sos)")


def lower_verify(spec: nodes.Verify | None, scope: Scope, ir_subsystems: list[str],
                 lyapunov: list[ir.LyapunovIR], model_dir: Path) -> ir.StrategyIR:
    kinds_for = {n: {ly.kind for ly in lyapunov if n in ly.subsystems} for n in ir_subsystems}
    if spec is None:
        return ir.StrategyIR(steps=default_steps(ir_subsystems, kinds_for), span=None)
    es = _entries(spec.settings, scope)
    solver = "builtin"
    margin, delta = "1e-4", "1e-4"
    steps: list[tuple[str, Span | None]] = []
    options: dict = {}
    levels = None

    def attempt(fn):
        try:
            return fn()
        except EvalError:
            return None

    if "solver" in es:
        solver = attempt(lambda: S.name(es["solver"], scope, SOLVERS)) or solver
    if "margin" in es:
        margin = attempt(lambda: S.number(es["margin"], scope, nonneg=True)) or margin
    if "delta" in es:
        delta = attempt(lambda: S.number(es["delta"], scope, positive=True)) or delta
    if "steps" in es:
        v = es["steps"].value
        if not isinstance(v, nodes.ListLiteral):
            scope.error("E306", "`steps` must be a list, e.g. [local, reach(quadratic)]", v.span)
        else:
            for item in v.items:
                st = attempt(lambda item=item: _step_text(item, scope))
                if st is None:
                    continue
                if st[0] in [s for s, _ in steps]:
                    scope.error("E306", f"step {st[0]} is listed twice", st[1])
                    continue
                steps.append(st)
    for key, kind in OPTION_KEYS.items():
        if key not in es:
            continue
        e = es[key]
        val = attempt(lambda e=e, kind=kind: (
            _int_or_text(S.number(e, scope, positive=True)) if kind == "number" else
            S.integer(e, scope, minimum=1) if kind == "int" else
            S.name(e, scope, LEVEL_SEARCH) if kind == "name" else
            S.name(e, scope, LOCAL_GAINS) if kind == "local_gains" else
            S.name(e, scope, CERTIFICATE_FORMS) if kind == "certificate" else
            S.name(e, scope, SYSTEM_ROLES) if kind == "system" else
            S.name(e, scope, CCT_METHODS) if kind == "cct_bound" else S.generic(e, scope)))
        if val is not None:
            options[key] = val
    if "levels" in es:
        levels = attempt(lambda: _levels(es["levels"], scope, ir_subsystems, kinds_for, model_dir))
    if "faults" in es:
        faults = attempt(lambda: _faults(es["faults"], scope, model_dir))
        if faults is not None:
            options["faults"] = faults
    step_names = [s for s, _ in steps] if "steps" in es else default_steps(ir_subsystems, kinds_for)
    if "steps" in es:
        check_prerequisites(steps, kinds_for, levels is not None, scope)
    return ir.StrategyIR(solver, margin, delta, tuple(step_names), options, levels, spec.span)


def _entries(block: nodes.Settings, scope: Scope) -> dict:
    out = {}
    for e in block.entries:
        key = e.key if isinstance(e, nodes.SettingValue) else e.key.name
        if key in out:
            scope.error("E102", f"`{key}` is set twice in verify", e.span)
            continue
        if key not in KEYS:
            scope.error("E305", f"unknown setting `{key}` in verify", e.span,
                        hint=_suggest(key, KEYS) or f"known settings: {', '.join(sorted(KEYS))}")
            continue
        want = KEYS[key]
        if want != "any" and (want == "block") != isinstance(e, nodes.SettingBlock):
            form = f"`{key} {{ ... }}`" if want == "block" else f"`{key} = ...`"
            scope.error("E305", f"`{key}` in verify is written {form}", e.span)
            continue
        out[key] = e
    return out


def default_steps(names: list[str], kinds_for: dict[str, set[str]]) -> tuple[str, ...]:
    """Without `verify { steps = ... }`: the paper's order, for the candidates every subsystem has."""
    def everyone(kind: str) -> bool:
        return bool(names) and all(kind in kinds_for[n] or (kind == "neural" and "weights" in kinds_for[n])
                                   for n in names)
    steps = []
    if everyone("quadratic"):
        steps += ["local", "reach(quadratic)"]
        for k in ("neural", "polynomial", "sos"):
            if everyone(k):
                steps.append(f"reach({k})")
    return tuple(steps)


def check_prerequisites(steps, kinds_for: dict[str, set[str]], fixed_levels: bool, scope: Scope) -> None:
    seen: list[str] = []
    for step, span in steps:
        need = "quadratic" if step == "local" else step[len("reach("):-1]
        accepted = {need} | ({"weights"} if need == "neural" else set()) | ({"neural"} if need == "weights" else set())
        missing = [n for n, ks in kinds_for.items() if not (ks & accepted)]
        if missing:
            shown = ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
            scope.error("E304", f"step {step} needs a {need} Lyapunov candidate for every subsystem; "
                        f"missing for {shown}", span, hint=f"add `lyapunov {need} {{ ... }}`")
        if step != "local" and "local" not in seen and not fixed_levels:
            scope.error("E304", f"step {step} needs the local step before it (its levels start from there)", span,
                        hint="steps = [local, ...], or fix the levels with `levels = \"LEVELS.json\"`")
        seen.append(step)


# ---------------------------------------------------------------- faults
class _Named:
    """One file name of the `faults` string, with the string's place for diagnostics."""
    def __init__(self, text: str, span):
        self.text, self.span = text, span


def _faults(e, scope: Scope, model_dir: Path) -> list[dict]:
    """`faults = "F.net, G.net"`: fault-on models of this (post-fault) network, each a .net file
    beside it with `verify { system = fault_on }`. Their IRs are kept in the options (without
    source spans), so ir.json and the certificate hold everything the CCT bounds rest on; the
    subsystems and states are compared with this model's when it is run (verify/steps/fault.py)."""
    from cvnl_lang.diagnostics import ModelError
    v = e.value
    if not isinstance(v, nodes.String) or not v.text.replace(",", " ").split():
        raise scope.error("E308", '`faults` names fault-on model files in one string, e.g. '
                          '"case_fault_bus16.net, case_fault_bus21.net"', v.span)
    out, names = [], set()
    for text in v.text.replace(",", " ").split():
        item = _Named(text, v.span)
        path = model_dir / item.text
        if not path.is_file():
            raise scope.error("E308", f"no fault-on model {item.text}", item.span)
        from cvnl_lang.semantics import load_model
        try:
            fault_ir = load_model(path)
        except ModelError as err:
            first = err.diagnostics[0] if err.diagnostics else None
            raise scope.error("E308", f"the fault-on model {item.text} has errors"
                              + (f": {first.code} {first.message}" if first else ""), item.span) from None
        if fault_ir.strategy.options.get("system") != "fault_on":
            raise scope.error("E308", f"{item.text} is not a fault-on model", item.span,
                              hint="a fault-on model says `verify { system = fault_on }`")
        if fault_ir.strategy.options.get("faults"):
            raise scope.error("E308", f"the fault-on model {item.text} lists faults of its own", item.span)
        name = Path(item.text).stem
        if name in names:
            raise scope.error("E308", f"the fault {name} is listed twice", item.span)
        names.add(name)
        out.append({"name": name, "file": item.text, "model": fault_ir.to_json(with_spans=False)})
    return out


# ---------------------------------------------------------------- levels
def _levels(e, scope: Scope, names: list[str], kinds_for, model_dir: Path) -> dict:
    if isinstance(e, nodes.SettingValue):
        rel = S.string(e, scope)
        path = (model_dir / rel)
        try:
            data = json.loads(path.read_text(encoding="utf-8"), parse_float=str, parse_int=str)
        except (OSError, UnicodeDecodeError) as err:
            raise scope.error("E307", f"cannot read levels file {rel}: {err}", e.value.span) from None
        except json.JSONDecodeError as err:
            raise scope.error("E307", f"levels file {rel} is not valid JSON: {err}", e.value.span) from None
        problems: list[str] = []
        out = validate_levels(data, names, kinds_for, problems)
        for p in problems:
            scope.error("E307", f"levels file {rel}: {p}", e.value.span)
        return out
    data = {}
    for sub in e.block.entries:
        if not isinstance(sub, nodes.SettingBlock):
            raise scope.error("E307", "levels { S[1] { quadratic { local = ...; roa = [...] } } }", sub.span)
        n = resolve_lvalue(sub.key, scope)
        per_kind = {}
        for k in sub.block.entries:
            if not isinstance(k, nodes.SettingBlock):
                raise scope.error("E307", "levels of a subsystem are given per kind: quadratic { ... }", k.span)
            vals = {}
            for v in k.block.entries:
                if not isinstance(v, nodes.SettingValue):
                    raise scope.error("E307", "expected `local = ...` or `roa = [...]`", v.span)
                vals[v.key] = S.generic_value(v.value, scope)
            per_kind[k.key.name] = vals
        data[n] = per_kind
    problems = []
    out = validate_levels(data, names, kinds_for, problems)
    for p in problems:
        scope.error("E307", p, e.span)
    return out


def _level_text(v, where: str, problems: list[str]) -> str | None:
    if isinstance(v, bool) or not isinstance(v, (str, int)):
        problems.append(f"{where} must be a number")
        return None
    t = str(v)
    try:
        q = Fraction(t)
    except (ValueError, ZeroDivisionError):
        problems.append(f"{where} is not a number: {t!r}")
        return None
    if q < 0:
        problems.append(f"{where} must not be negative")
        return None
    return t


def validate_levels(data, names: list[str], kinds_for: dict[str, set[str]] | None,
                    problems: list[str]) -> dict:
    """LEVELS.json shape: {"S1": {"quadratic": {"local": "0.22", "roa": ["0.22", "1.96"]}}} with
    exact numbers as strings (or JSON numbers read as text). Problems are appended as messages."""
    out: dict = {}
    if not isinstance(data, dict):
        problems.append("levels must be an object {subsystem: {kind: {...}}}")
        return out
    for sub in sorted(data):
        if sub not in names:
            problems.append(f"unknown subsystem {sub!r}" + (f" (did you mean {_suggest(sub, names)[13:-2]!r}?)"
                                                            if _suggest(sub, names) else ""))
            continue
        per = data[sub]
        if not isinstance(per, dict):
            problems.append(f"{sub}: expected an object of kinds")
            continue
        out[sub] = {}
        for kind in sorted(per):
            if kind not in REACH_KINDS:
                problems.append(f"{sub}: unknown kind {kind!r}")
                continue
            if kinds_for is not None and kind not in kinds_for.get(sub, set()):
                problems.append(f"{sub}: levels for {kind}, but {sub} has no {kind} candidate")
            vals = per[kind]
            if not isinstance(vals, dict):
                problems.append(f"{sub}.{kind}: expected {{\"local\": ..., \"roa\": [...]}}")
                continue
            entry = {}
            for key in sorted(vals):
                if key == "local":
                    t = _level_text(vals[key], f"{sub}.{kind}.local", problems)
                    if t is not None:
                        entry["local"] = t
                elif key == "roa":
                    seq = vals[key]
                    if not isinstance(seq, list) or not seq:
                        problems.append(f"{sub}.{kind}.roa must be a non-empty list")
                        continue
                    texts = [_level_text(x, f"{sub}.{kind}.roa[{i + 1}]", problems) for i, x in enumerate(seq)]
                    if all(t is not None for t in texts):
                        entry["roa"] = texts
                else:
                    problems.append(f"{sub}.{kind}: unknown key {key!r} (expected local, roa)")
            out[sub][kind] = entry
    return out
