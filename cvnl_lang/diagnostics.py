"""Source spans and diagnostics shared by every stage of cvnlc.

A diagnostic always points at source (``file:line:col``) and carries a stable code:
E0xx syntax, E1xx names/imports, E2xx dimensions/couplings/domains, E3xx strategy and
Lyapunov specs, E4xx tools. Stages collect diagnostics and raise :class:`ModelError` once,
so a user sees every error of a stage together.
"""
from __future__ import annotations

import difflib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True, order=True)
class Span:
    path: str
    line: int
    col: int
    end_line: int
    end_col: int

    def to_json(self) -> dict:
        return {"path": self.path, "line": self.line, "col": self.col,
                "end_line": self.end_line, "end_col": self.end_col}

    @staticmethod
    def from_json(d: dict | None) -> "Span | None":
        if d is None:
            return None
        return Span(d["path"], d["line"], d["col"], d["end_line"], d["end_col"])

    def __str__(self) -> str:
        return f"{self.path}:{self.line}:{self.col}"


UNKNOWN_SPAN = Span("<unknown>", 0, 0, 0, 0)


@dataclass(frozen=True)
class Instance:
    """Which expansion of a loop or template a diagnostic came from (``D3``, ``D1 <- D2``, ``i = 4``).

    One mistake in a loop body is met once per iteration; :func:`merge_instances` turns those into
    one diagnostic whose note lists the instances. ``looped``: the label comes from a loop, so it is
    worth a note even when only one instance failed."""

    label: str
    looped: bool = False


@dataclass(frozen=True)
class Diagnostic:
    code: str
    message: str
    span: Span | None = None
    severity: str = "error"  # "error" | "warning" | "note"
    notes: tuple[str, ...] = ()
    hint: str | None = None
    instance: Instance | None = field(default=None, compare=False)  # folded into a note when merged

    def to_json(self) -> dict:
        s = self.span
        return {"code": self.code, "severity": self.severity, "message": self.message,
                "path": s.path if s else None, "line": s.line if s else None,
                "col": s.col if s else None, "notes": list(self.notes), "hint": self.hint}

    def render(self, source_text: str | None = None) -> str:
        """``model.net:12:5: error[E203]: ...`` then the source line and a caret underline."""
        where = f"{self.span}: " if self.span else ""
        out = [f"{where}{self.severity}[{self.code}]: {self.message}"]
        if self.span and self.span.line > 0:
            text = source_text if source_text is not None else _read_source(self.span.path)
            if text is not None:
                lines = text.splitlines()
                if 1 <= self.span.line <= len(lines):
                    src = lines[self.span.line - 1]
                    end = self.span.end_col if self.span.end_line == self.span.line else len(src) + 1
                    src, col, end = _source_window(src, self.span.col, end)
                    width = max(1, end - col)
                    out.append(f"  {self.span.line:>4} | {src}")
                    out.append("       | " + " " * (col - 1) + "^" * width)
        out.extend(f"  = note: {n}" for n in self.notes)
        if self.hint:
            out.append(f"  = help: {self.hint}")
        return "\n".join(out)


MAX_SHOWN_SOURCE = 160  # a generated or hostile file can have a line of megabytes


def _source_window(src: str, col: int, end: int) -> tuple[str, int, int]:
    """The part of a long source line around the span, with `...` where it is cut, and the
    span's columns in that part."""
    if len(src) <= MAX_SHOWN_SOURCE:
        return src, col, end
    left = max(0, col - 1 - MAX_SHOWN_SOURCE // 4)
    right = min(len(src), left + MAX_SHOWN_SOURCE)
    head = "..." if left > 0 else ""
    tail = "..." if right < len(src) else ""
    shift = len(head) - left
    return head + src[left:right] + tail, col + shift, min(end, right + 1) + shift


def _read_source(path: str) -> str | None:
    try:
        return Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError, ValueError):
        return None


def sort_key(d: Diagnostic):
    s = d.span or UNKNOWN_SPAN
    return (s.path, s.line, s.col, d.code)


MAX_LISTED = 10  # names listed in a note or hint before "and N more"


def natural_key(text: str) -> tuple:
    """D2 before D10: digit runs compare as numbers."""
    return tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", text) if t)


def listing(names, limit: int = MAX_LISTED) -> str:
    """`a, b, c` in natural order, cut after ``limit`` names with "and N more"."""
    names = sorted(set(names), key=natural_key)
    shown = ", ".join(names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def did_you_mean(name: str, candidates, what: str) -> str | None:
    """The hint for an unknown ``name``: the closest candidate, else the candidates (``what``: "states",
    "subsystems", ...); None when there are none. A match ignoring case counts as closest."""
    candidates = list(dict.fromkeys(candidates))
    if not candidates:
        return None
    by_lower = {c.lower(): c for c in candidates}
    close = difflib.get_close_matches(name.lower(), list(by_lower), n=1)
    if close:
        return f"did you mean `{by_lower[close[0]]}`?"
    return f"{what}: {listing(candidates)}"


def _shape(message: str) -> str:
    """A message with its numbers masked: the same mistake met in instance 3 and in instance 4 names
    `D3.x1` and `D4.x1`, or index 5 and index 6."""
    return re.sub(r"\d+", "#", message)


def _merged(group: list[Diagnostic]) -> Diagnostic:
    """One diagnostic for a mistake met in several instances of a loop or template."""
    group = sorted(group, key=lambda d: natural_key(d.instance.label))
    first = group[0]
    labels = [d.instance.label for d in group]
    if len(group) == 1:
        if not first.instance.looped:
            return Diagnostic(first.code, first.message, first.span, first.severity, first.notes, first.hint)
        note = f"in loop instance {first.instance.label}"
    else:
        sep = "; " if any("," in label for label in labels) else ", "
        shown = sep.join(labels[:MAX_LISTED]) + (f" and {len(labels) - MAX_LISTED} more"
                                                  if len(labels) > MAX_LISTED else "")
        note = f"in {len(labels)} instances: {shown}"
        if len({d.message for d in group}) > 1:
            note += f" (the message above is for {labels[0]})"
    return Diagnostic(first.code, first.message, first.span, first.severity, first.notes + (note,), first.hint)


def merge_instances(diags: list[Diagnostic]) -> list[Diagnostic]:
    """One diagnostic per source location and mistake, sorted by location.

    Diagnostics with the same code, severity and span whose messages differ at most in numbers, each
    from a different instance, are one mistake in a loop or template body: they become one diagnostic
    whose note lists the instances in natural order. Where one instance reports two such diagnostics
    they are two mistakes and stay apart. Exact repeats of a diagnostic without an instance are dropped."""
    plain: dict[tuple, Diagnostic] = {}
    groups: dict[tuple, list[Diagnostic]] = {}
    for d in diags:
        if d.instance is None:
            plain.setdefault((d.code, d.severity, d.span, d.message), d)
        else:
            groups.setdefault((d.code, d.severity, d.span, _shape(d.message)), []).append(d)
    out = list(plain.values())
    for group in groups.values():
        labels = [d.instance.label for d in group]
        if len(set(labels)) == len(labels):
            out.append(_merged(group))
            continue
        exact: dict[str, list[Diagnostic]] = {}
        for d in group:
            exact.setdefault(d.message, []).append(d)
        for same in exact.values():
            unique = list({d.instance.label: d for d in reversed(same)}.values())
            out.append(_merged(unique))
    return sorted(out, key=sort_key)


class ModelError(Exception):
    """Raised by a stage that found errors in the user's model (exit code 3)."""

    exit_code = 3

    def __init__(self, diagnostics: list[Diagnostic]):
        self.diagnostics = sorted(diagnostics, key=sort_key)
        super().__init__("\n".join(d.message for d in self.diagnostics))


class ToolMissing(Exception):
    """An external tool (dReal, z3, cvc5) is needed but absent (exit code 4)."""

    exit_code = 4

    def __init__(self, diagnostic: Diagnostic):
        self.diagnostics = [diagnostic]
        super().__init__(diagnostic.message)


@dataclass
class DiagnosticBag:
    """Collects the diagnostics of one stage; ``raise_if_errors`` ends the stage."""

    items: list[Diagnostic] = field(default_factory=list)

    def error(self, code: str, message: str, span: Span | None, *, notes=(), hint=None,
              instance: Instance | None = None) -> None:
        self.items.append(Diagnostic(code, message, span, "error", tuple(notes), hint, instance))

    def warning(self, code: str, message: str, span: Span | None, *, notes=(), hint=None,
                instance: Instance | None = None) -> None:
        self.items.append(Diagnostic(code, message, span, "warning", tuple(notes), hint, instance))

    @property
    def has_errors(self) -> bool:
        return any(d.severity == "error" for d in self.items)

    def raise_if_errors(self) -> None:
        if self.has_errors:
            raise ModelError(self.items)


def diagnostics_json(diags: list[Diagnostic]) -> str:
    return json.dumps([d.to_json() for d in diags], indent=2)
