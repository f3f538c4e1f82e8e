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
    from nbstrip import problems

    nbs = sorted((ROOT / "notebooks").glob("*.ipynb"))
    assert len(nbs) >= 9
    checks = 0
    for nb in nbs:
        data = json.loads(nb.read_text())
        assert problems(data) == [], f"{nb.name}: {problems(data)} (run python tests/nbstrip.py {nb})"
        checks += sum("".join(c["source"]).count("\nassert ") for c in data["cells"] if c["cell_type"] == "code")
    assert checks >= 8, "too few deterministic values are checked in the notebooks"


def test_notebooks_teach_and_stay_thin():
    """Each opens with what you will learn, the paper section and the package files, ends with
    experiments to try, and defines no nn.Module or training loop of its own."""
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(nb.read_text())["cells"]
        text = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "markdown")
        first = "".join(cells[0]["source"])
        assert cells[0]["cell_type"] == "markdown" and "What you will learn" in first, nb.name
        assert re.search(r"Sec\. \d|Eq\. \d|Table \d|Fig\. \d", first), f"{nb.name}: no paper section in the intro"
        assert re.search(r"`(purposer_lite|data_synth)/\w+\.py`", text), f"{nb.name}: links no package file"
        assert re.search(r"(Experiments to try|Where next)", "".join(cells[-1]["source"])), f"{nb.name}: no experiments at the end"
        code = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
        assert not re.search(r"class \w+\((nn\.|torch\.nn\.)?Module\)", code), f"{nb.name} defines an nn.Module"
        assert ".backward()" not in code and "optimizer.step" not in code and "opt.step" not in code, \
            f"{nb.name} has a training loop of its own"


def test_nbval_fails_on_a_wrong_value(tmp_path):
    """The notebooks' checks are real: a wrong expected value makes nbval fail."""
    import subprocess
    import sys

    nb = json.loads((ROOT / "notebooks" / "01_synthetic_scenes.ipynb").read_text())
    cell = next(c for c in nb["cells"] if "assert (round(scene.size[0], 2)" in "".join(c["source"]))
    src = "".join(cell["source"])
    wrong = re.sub(r"== \(\d+\.\d+, \d+\.\d+\)", "== (9.99, 9.99)", src)
    assert wrong != src, "the expected room size is no longer written as == (x.xx, y.yy)"
    cell["source"] = wrong.splitlines(keepends=True)
    (tmp_path / "wrong.ipynb").write_text(json.dumps(nb))
    r = subprocess.run([sys.executable, "-m", "pytest", "--nbval-lax", "-q", "-p", "no:cacheprovider", "wrong.ipynb"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0 and "AssertionError" in r.stdout, r.stdout[-2000:]
