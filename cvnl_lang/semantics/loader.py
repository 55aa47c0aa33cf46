"""Imports: `import oscillators` loads cvnl_lang/stdlib/oscillators.net; `import "lib/x.net"`
loads a file relative to the importing file. Cycles are reported (E104) with the chain.

The templates a file may use are its own and those of the files it imports directly.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from cvnl_lang.diagnostics import DiagnosticBag, ModelError
from cvnl_lang.syntax import nodes
from cvnl_lang.syntax.parser import parse_file, parse_text

STDLIB_DIR = Path(__file__).resolve().parent.parent / "stdlib"


def stdlib_modules() -> list[str]:
    return sorted(p.stem for p in STDLIB_DIR.glob("*.net"))


@dataclass
class TemplateRef:
    template: nodes.Template
    module: str  # path of the file that defines it


@dataclass
class LoadedModel:
    root: nodes.Module
    templates: dict[str, TemplateRef] = field(default_factory=dict)
    modules: dict[str, nodes.Module] = field(default_factory=dict)  # resolved path -> syntax tree


_PARSED: dict[tuple[str, str], tuple[str, nodes.Module]] = {}


def _parse_cached(path: Path, key: str) -> nodes.Module:
    """Files are parsed once per process for the same text (the stdlib, in tests and editors)."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError, ValueError):
        return parse_file(path)  # reports the problem as a diagnostic
    hit = _PARSED.get((key, str(path)))
    if hit is not None and hit[0] == text:
        return hit[1]
    mod = parse_text(text, str(path))
    if len(_PARSED) > 64:
        _PARSED.clear()
    _PARSED[(key, str(path))] = (text, mod)
    return mod


class _Loader:
    def __init__(self, bag: DiagnosticBag):
        self.bag = bag
        self.modules: dict[str, nodes.Module] = {}
        self.failed: set[str] = set()

    def load(self, path: Path, stack: tuple[str, ...]) -> nodes.Module | None:
        try:
            key = str(path.resolve())
        except (OSError, RuntimeError):
            key = str(path)
        if key in self.modules:
            return self.modules[key]
        if key in self.failed:
            return None
        try:
            mod = _parse_cached(path, key)
        except ModelError as e:
            self.bag.items.extend(e.diagnostics)
            self.failed.add(key)
            return None
        self.modules[key] = mod
        for it in mod.items:
            if isinstance(it, nodes.Import):
                self._import(it, Path(key), stack + (key,))
        return mod

    def resolve(self, imp: nodes.Import, importer: Path) -> Path | None:
        if imp.module is not None:
            p = STDLIB_DIR / f"{imp.module}.net"
            if not p.is_file():
                avail = ", ".join(stdlib_modules())
                self.bag.error("E103", f"unknown module `{imp.module}`", imp.span,
                               hint=f"standard modules: {avail}; import a file with import \"path.net\"")
                return None
            return p.resolve()
        p = (importer.parent / imp.path)
        if not p.is_file():
            self.bag.error("E103", f"imported file not found: {imp.path}", imp.span,
                           notes=(f"looked for {p}",))
            return None
        return p.resolve()

    def _import(self, imp: nodes.Import, importer: Path, stack: tuple[str, ...]) -> None:
        target = self.resolve(imp, importer)
        if target is None:
            return
        if str(target) in stack:
            chain = list(stack[stack.index(str(target)):]) + [str(target)]
            self.bag.error("E104", "import cycle", imp.span,
                           notes=(" -> ".join(Path(c).name for c in chain),))
            return
        self.load(target, stack)


def _own_templates(mod: nodes.Module) -> list[nodes.Template]:
    return [it for it in mod.items if isinstance(it, nodes.Template)]


def load(path: str | Path, bag: DiagnosticBag) -> LoadedModel | None:
    """Parse a model and everything it imports; collect templates. Errors go to ``bag``."""
    root_path = Path(path)
    loader = _Loader(bag)
    root = loader.load(root_path, ())  # diagnostics show the root's path as the user gave it
    if root is None:
        return None
    model = LoadedModel(root, modules=loader.modules)
    # the root's templates, then those of its direct imports (a name defined twice is an error)
    sources: list[tuple[nodes.Template, str]] = [(t, root.path) for t in _own_templates(root)]
    for it in root.items:
        if isinstance(it, nodes.Import):
            target = _resolve_quiet(it, Path(root.path))
            if target is not None and str(target) in loader.modules:
                sources += [(t, str(target)) for t in _own_templates(loader.modules[str(target)])]
    for t, where in sources:
        prev = model.templates.get(t.name)
        if prev is not None:
            if prev.template is t:
                continue
            bag.error("E102", f"template `{t.name}` is defined twice", t.span,
                      notes=(f"first defined at {prev.template.span}",))
            continue
        model.templates[t.name] = TemplateRef(t, where)
    return model


def _resolve_quiet(imp: nodes.Import, importer: Path) -> Path | None:
    if imp.module is not None:
        p = STDLIB_DIR / f"{imp.module}.net"
    else:
        p = importer.parent / imp.path
    return p.resolve() if p.is_file() else None
