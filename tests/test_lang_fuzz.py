"""Fuzzing the front end: random mutations of the shipped .net files and random token streams
must give exit 0 or 3 from `cvnlc check` / `cvnlc fmt`, never an internal error or a traceback.

Size: CVNL_FUZZ_SCALE (default 1.0 = 10,000 inputs in all); the last test checks the count of
inputs that actually ran. Inputs run in-process through
`cvnl_lang.cli.main`. For speed the test registers only the subcommands it fuzzes (check, fmt)
in the argument parser: building all ten argparse subparsers per call would cost more than the
front end itself; the dispatch and exception mapping of `main` are unchanged.
"""
from __future__ import annotations

import contextlib
import io
import os
import random
from pathlib import Path

import pytest

from cvnl_lang import cli

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
SCALE = float(os.environ.get("CVNL_FUZZ_SCALE", "1.0"))
TOTAL = max(1, int(10_000 * SCALE))
# inputs actually run through the CLI, per fuzz test, counted where each input runs
RAN: dict[str, int] = {}
SEEDS = sorted((ROOT / "examples").rglob("*.net")) + sorted((ROOT / "cvnl_lang/stdlib").glob("*.net")) + [
    ROOT / "tests/lang_cases/templates_ok.net"]

TOKENS = ["network", "template", "coupling", "subsystem", "state", "der", "param", "for", "in", "import",
          "lyapunov", "verify", "sum", "quadratic", "neural", "polynomial", "weights", "sos", "identity",
          "steps", "local", "reach", "levels", "Q", "V", "hidden", "zubov", "training", "path", "target",
          "source", "nonzeros", "len", "sin", "tanh", "log", "sqrt", "x", "x1", "S", "mu", "k", "A", "B",
          "{", "}", "[", "]", "(", ")", ",", ";", ":", ".", "..", "=", "+=", "<-", "+", "-", "*", "/", "^",
          "0", "1", "2", "0.5", "-1", "1e-3", "1e999", "9^9^9", "10", '"a.net"', '"x"', "#", "\n", "$", "'",
          "__import__", '"os"', "\x00", "é", "1..10", "S[1]", "x[k]"]


def _seeds() -> tuple[list[str], list[float]]:
    """Every example and stdlib module; the four vdp10 files (the largest, with their 10x10
    matrices) get a quarter of the draws together, so the fuzz budget buys more inputs."""
    texts = [p.read_text(encoding="utf-8") for p in SEEDS]
    big = [p.parent.name == "vdp10" for p in SEEDS]
    n_big = sum(big) or 1
    n_small = (len(SEEDS) - sum(big)) or 1
    return texts, [0.25 / n_big if b else 0.75 / n_small for b in big]


def _fast_parser():
    """Only the fuzzed subcommands, built the way `cli.build_parser` builds them."""
    import argparse

    parser = argparse.ArgumentParser(prog="cvnlc", epilog=cli.EPILOG)
    parser.add_argument("--version", action="store_true")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    available = {k: cli.COMMANDS[k] for k in ("check", "fmt")}
    for name, (module, help_text) in available.items():
        p = sub.add_parser(name, help=help_text)
        p.set_defaults(_module=module)
    return parser, available


def _mutate(text: str, rng: random.Random) -> str:
    s = list(text)
    for _ in range(rng.choice([1, 1, 1, 2, 3, 8])):
        op = rng.random()
        i = rng.randrange(len(s) + 1)
        if op < 0.3 and s:  # delete a character
            del s[min(i, len(s) - 1)]
        elif op < 0.55:  # insert a token
            s[i:i] = list(rng.choice(TOKENS) + rng.choice(["", " "]))
        elif op < 0.7 and s:  # replace a character
            s[min(i, len(s) - 1)] = rng.choice("{}[]()=,;:.-+*/^0123456789xS\"#\n ")
        elif op < 0.85:  # duplicate a line
            lines = "".join(s).splitlines(keepends=True)
            if lines:
                k = rng.randrange(len(lines))
                lines.insert(rng.randrange(len(lines) + 1), lines[k])
                s = list("".join(lines))
        else:  # delete a line
            lines = "".join(s).splitlines(keepends=True)
            if lines:
                del lines[rng.randrange(len(lines))]
                s = list("".join(lines))
    return "".join(s)


def _token_stream(rng: random.Random) -> str:
    n = rng.randint(1, 40)
    return " ".join(rng.choice(TOKENS) for _ in range(n))


def _check_all(inputs, tmp_path: Path, monkeypatch, name: str, command="check") -> dict[int, int]:
    monkeypatch.setattr(cli, "build_parser", _fast_parser)
    # the mutated file lives next to copies of the example directories so relative imports resolve
    path = tmp_path / "fuzz.net"
    codes: dict[int, int] = {}
    RAN[name] = 0
    for k, text in enumerate(inputs):
        path.write_text(text, encoding="utf-8", errors="surrogateescape")
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = cli.main([command, str(path)] if command == "fmt" else ["check", str(path)])
        RAN[name] += 1
        codes[rc] = codes.get(rc, 0) + 1
        assert rc in (0, 3), f"input #{k} gave exit {rc}:\n{text}\n---\n{err.getvalue()[-2000:]}"
        assert "Traceback" not in err.getvalue() and "internal error" not in err.getvalue(), text
    return codes


def test_fuzzed_mutations_of_the_examples(tmp_path, monkeypatch):
    rng = random.Random(20240)
    texts, weights = _seeds()
    n = TOTAL * 6 // 10
    inputs = [_mutate(rng.choices(texts, weights)[0], rng) for _ in range(n)]
    codes = _check_all(inputs, tmp_path, monkeypatch, "mutations")
    assert RAN["mutations"] == n
    assert codes.get(3, 0) > 0 and codes.get(0, 0) > 0  # both outcomes are exercised


def test_fuzzed_token_streams(tmp_path, monkeypatch):
    rng = random.Random(7)
    n = TOTAL * 3 // 10
    _check_all([_token_stream(rng) for _ in range(n)], tmp_path, monkeypatch, "token streams")
    assert RAN["token streams"] == n


def test_fuzzed_fmt(tmp_path, monkeypatch):
    rng = random.Random(11)
    texts, weights = _seeds()
    n = TOTAL - TOTAL * 6 // 10 - TOTAL * 3 // 10
    inputs = [_mutate(rng.choices(texts, weights)[0], rng) if k % 2 else _token_stream(rng) for k in range(n)]
    _check_all(inputs, tmp_path, monkeypatch, "fmt", command="fmt")
    assert RAN["fmt"] == n


def test_the_fuzz_size_is_as_asked():
    """Runs after the three fuzz tests above (pytest keeps file order): the inputs they ran."""
    if set(RAN) != {"mutations", "token streams", "fmt"}:
        pytest.skip("the fuzz tests did not all run in this session")
    ran = sum(RAN.values())
    assert ran == TOTAL
    if SCALE >= 1.0:
        assert ran >= 10_000
