"""The README's "Write your first model": the model it shows is the shipped example, byte for byte,
and `cvnlc verify` certifies that example as the README says (exit 0, every level positive, a region
at least Step 1's set, the area the README quotes)."""
from __future__ import annotations

import contextlib
import io
import json
import re
from fractions import Fraction
from pathlib import Path

import pytest

from cvnl_lang.cli import main

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
FIRST_MODEL = ROOT / "examples/getting_started/first.net"
BEGIN, END = "<!-- first-model -->", "<!-- /first-model -->"


def _readme() -> str:
    return README.read_text(encoding="utf-8")


def readme_first_model(text: str) -> str:
    """The one fenced block between the markers, as a file's text (each line ending in a newline)."""
    assert text.count(BEGIN) == 1 and text.count(END) == 1, "the README needs exactly one pair of markers"
    between = text[text.index(BEGIN) + len(BEGIN):text.index(END)]
    lines = between.strip("\n").split("\n")
    assert lines[0] == "```" and lines[-1] == "```", "the markers must enclose exactly one fenced block"
    body = lines[1:-1]
    assert "```" not in body, "the markers must enclose exactly one fenced block"
    return "".join(line + "\n" for line in body)


def readme_quoted_area(text: str) -> str:
    """The total area on the result line the README quotes after the first model."""
    after = text[text.index(END):]
    match = re.search(r"result: certified; total certified area (\d+\.\d+)", after)
    assert match, "the README quotes no result line for the first model"
    return match.group(1)


def test_the_readme_shows_the_shipped_first_model_byte_for_byte():
    assert readme_first_model(_readme()).encode("utf-8") == FIRST_MODEL.read_bytes()


def test_the_extraction_notices_an_edit():
    text = _readme()
    edited = text.replace("Duffing(d = 0.8)", "Duffing(d = 0.9)", 1)
    assert edited != text
    assert readme_first_model(edited).encode("utf-8") != FIRST_MODEL.read_bytes()
    with pytest.raises(AssertionError):
        readme_first_model(text.replace(END, "", 1))


def test_the_readme_links_the_language_reference_and_the_benchmarks():
    text = _readme()
    for target in ("cvnl_lang/grammar/LANGUAGE.md", "benchmarks/README.md"):
        assert f"]({target})" in text
        assert (ROOT / target).is_file()
    # the getting-started path comes before the benchmark notes' pointer and the command table
    assert text.index(END) < text.index("## Commands") < text.index("## Benchmarks")


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.mark.slow
def test_cvnlc_verify_certifies_the_first_model_as_the_readme_says(tmp_path):
    out_dir = tmp_path / "first"
    rc, out, err = _run(["verify", str(FIRST_MODEL), "-o", str(out_dir), "--jobs", "1",
                         "--no-plots", "--no-estimates"])
    assert rc == 0, out + err
    certificate = json.loads((out_dir / "certificate.json").read_text(encoding="utf-8"))
    assert certificate["result"] == "certified"
    region = certificate["region"]
    assert set(region) == {"A", "B"}
    local = next(step for step in certificate["steps"] if step["name"] == "local")
    assert local["ok"]
    for name, claim in region.items():
        assert claim["candidate"] == "quadratic"
        level = Fraction(claim["level"])
        assert level > 0, name
        # the same V_i as Step 1's, so the region contains Step 1's set
        assert level >= Fraction(local["levels"][name]), name
    report = json.loads((out_dir / "report.json").read_text(encoding="utf-8"))
    assert report["final_total_area"] > 0
    assert f"{report['final_total_area']:.2f}" == readme_quoted_area(_readme())
