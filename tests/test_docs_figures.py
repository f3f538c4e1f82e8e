"""Measured figures live in docs/results (generated from the benches' JSON) and the lab notes, not in the code:
a docstring or comment that quotes a measurement goes stale the day the model changes. This test reads every
docstring and comment of purposer_lite/ and data_synth/ and fails on a number with a unit of measurement
(cm, mm, m/s, %, ms, s, seconds, minutes, GFLOP/s) unless it states a bound or a definition ("within 2 cm",
"under 0.2 m/s", "at least 5 %", a constant's own comment), which is what a thing does, not what it measured."""
import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIGURE = re.compile(r"(?<![\w.])(\d+(?:\.\d+)?)\s?(cm|mm|m/s|%|ms|s|seconds|minutes|GFLOP/s)(?![\w/])")
# the words before a figure that make it a bound or a definition, not a measurement
BOUND = re.compile(r"(within|under|below|above|over|beyond|at least|at most|more than|less than|up to|every|"
                   r"per|each|no more than|than|of at most|by at most|[<>]=?)\s+(?:about\s+)?$", re.IGNORECASE)
CONSTANT = re.compile(r"^\s*[A-Za-z_][\w.]*\s*(?::[^=]+)?=\s*\S")


def _texts(path: Path):
    """(line, text, is_constant_comment) of every comment and docstring line of a module."""
    src = path.read_text()
    lines = src.splitlines()
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            yield tok.start[0], tok.string, bool(CONSTANT.match(lines[tok.start[0] - 1][:tok.start[1]]))
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                for i, text in enumerate(first.value.value.splitlines()):
                    yield first.lineno + i, text, False


def quoted_figures(path: Path, root: Path = ROOT) -> list:
    found = []
    for line, text, constant in _texts(path):
        if constant:
            continue
        for m in FIGURE.finditer(text):
            if not BOUND.search(text[:m.start()]):
                found.append(f"{path.relative_to(root)}:{line}: {m.group(0)!r} in {text.strip()[:90]!r}")
    return found


def test_the_scanner_tells_a_measurement_from_a_bound(tmp_path):
    p = tmp_path / "m.py"
    p.write_text('"""Holds feet still.\n\nMeasured: the error fell from 4.2 cm to 3.1 cm."""\n'
                 'LIMIT = 0.05  # 5 cm\n'
                 'def f():\n    """A foot within 1 cm of the floor and slower than 0.2 m/s is planted."""\n'
                 '    return 1  # trains in 3 minutes\n')
    hits = quoted_figures(p, tmp_path)
    assert sorted(h.split(": ")[1].split(" in ")[0] for h in hits) == ["'3 minutes'", "'3.1 cm'", "'4.2 cm'"], hits


@pytest.mark.parametrize("package", ["purposer_lite", "data_synth"])
def test_no_docstring_or_comment_quotes_a_measurement(package):
    found = [h for p in sorted((ROOT / package).rglob("*.py")) for h in quoted_figures(p)]
    assert not found, ("measured figures belong in docs/results (generated) or docs/results/notes.md, not in "
                       "the code:\n" + "\n".join(found))
