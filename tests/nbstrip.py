"""Notebooks are committed with every output stripped.

Cells whose printed values are deterministic and matter (a seeded room, FK of a turned root, the
dataset's size, metric known answers) *assert* those values, so nbval checks them from a stripped
notebook: a stored reference output would have to be committed, an assertion does not.

    python tests/nbstrip.py notebooks/*.ipynb

``tests/test_packaging.py`` checks that every committed notebook is in this state.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def strip(nb: dict) -> dict:
    for cell in nb["cells"]:
        cell.get("metadata", {}).pop("execution", None)
        if cell["cell_type"] == "code":
            cell["outputs"], cell["execution_count"] = [], None
    nb.get("metadata", {}).pop("widgets", None)
    return nb


def problems(nb: dict) -> list[str]:
    """What is stored that should not be (empty when the notebook is clean)."""
    out = []
    for i, cell in enumerate(nb["cells"]):
        if cell["cell_type"] == "code" and (cell.get("outputs") or cell.get("execution_count") is not None):
            out.append(f"cell {i} stores outputs or an execution count")
    if "widgets" in nb.get("metadata", {}):
        out.append("notebook metadata stores widget state")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("notebooks", nargs="+", type=Path)
    a = p.parse_args(argv)
    for path in a.notebooks:
        path.write_text(json.dumps(strip(json.loads(path.read_text())), indent=1, ensure_ascii=False) + "\n")
        print(f"{path}: {problems(json.loads(path.read_text())) or 'clean'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
