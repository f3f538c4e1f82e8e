"""environment.yml and pyproject.toml list the same dependencies; notebooks are committed stripped."""
import json
import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONDA_NAMES = {"pytorch": "torch"}   # conda package name -> PyPI name


def _name(req: str) -> str:
    return re.split(r"[<>=!~\[ ;]", req.strip(), maxsplit=1)[0].lower()


def _environment_requirements() -> dict:
    lines = (ROOT / "environment.yml").read_text().splitlines()
    start = lines.index("dependencies:")
    got = {}
    for line in lines[start + 1:]:
        m = re.match(r"^\s+-\s+(.+?)\s*(#.*)?$", line)
        if not m:
            continue
        req = m.group(1)
        if req.startswith("-e") or req.endswith(":") or _name(req) in ("python", "pip"):
            continue
        n = _name(req)
        got[CONDA_NAMES.get(n, n)] = CONDA_NAMES.get(n, n) + req[len(n):].replace(" ", "")
    return got


def test_environment_matches_pyproject():
    py = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = py["dependencies"] + sum(py["optional-dependencies"].values(), [])
    want = {_name(r): r.replace(" ", "") for r in reqs}
    assert _environment_requirements() == want


def test_notebooks_are_stripped():
    nbs = sorted((ROOT / "notebooks").glob("*.ipynb"))
    for nb in nbs:
        cells = json.loads(nb.read_text())["cells"]
        for c in cells:
            if c["cell_type"] == "code":
                assert not c.get("outputs") and c.get("execution_count") is None, f"{nb.name} has outputs"
