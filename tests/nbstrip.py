"""Notebook outputs: committed stripped, except the reference outputs of ``# NBVAL_CHECK_OUTPUT`` cells.

nbval compares a cell's new output with the one stored in the notebook; a stripped notebook has
nothing to compare with, so the check would be vacuous. Cells whose first line is
``# NBVAL_CHECK_OUTPUT`` therefore keep their (text) outputs; every other cell is stored empty.

    python tests/nbstrip.py notebooks/*.ipynb          # strip, keeping the reference outputs
    python tests/nbstrip.py --fill notebooks/*.ipynb   # run each notebook, then store only those

``tests/test_packaging.py`` checks that every committed notebook is in this state.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

MARK = "# NBVAL_CHECK_OUTPUT"


def is_checked(cell) -> bool:
    src = "".join(cell.get("source", []))
    return cell.get("cell_type") == "code" and src.lstrip().startswith(MARK)


def clean_outputs(outputs):
    """Only the text streams and plain-text results of a checked cell (no widgets, no images)."""
    kept = []
    for o in outputs:
        if o.get("output_type") == "stream":
            kept.append({"name": o["name"], "output_type": "stream", "text": o["text"]})
        elif o.get("output_type") in ("execute_result", "display_data") and "text/plain" in o.get("data", {}):
            kept.append({"data": {"text/plain": o["data"]["text/plain"]}, "metadata": {}, "output_type": o["output_type"],
                         **({"execution_count": o.get("execution_count")} if o["output_type"] == "execute_result" else {})})
    return kept


def strip(nb: dict) -> dict:
    for cell in nb["cells"]:
        cell.get("metadata", {}).pop("execution", None)
        if cell["cell_type"] != "code":
            continue
        if is_checked(cell):
            # nbval refuses a reference output of a cell that was never run: keep a count
            cell["outputs"] = clean_outputs(cell["outputs"])
            cell["execution_count"] = cell.get("execution_count") or 1
        else:
            cell["outputs"], cell["execution_count"] = [], None
    nb.get("metadata", {}).pop("widgets", None)
    return nb


def problems(nb: dict) -> list[str]:
    """What is stored that should not be (empty when the notebook is clean)."""
    out = []
    for i, cell in enumerate(nb["cells"]):
        if cell["cell_type"] != "code":
            continue
        if cell.get("execution_count") is not None and not is_checked(cell):
            out.append(f"cell {i} has an execution count")
        if is_checked(cell):
            if not cell["outputs"]:
                out.append(f"cell {i} is marked {MARK} but stores no reference output")
            elif clean_outputs(cell["outputs"]) != cell["outputs"]:
                out.append(f"cell {i} stores more than text outputs")
        elif cell["outputs"]:
            out.append(f"cell {i} stores outputs")
    if "widgets" in nb.get("metadata", {}):
        out.append("notebook metadata stores widget state")
    return out


def fill(path: Path, timeout: int = 900) -> None:
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    write(path, strip(json.loads(nbformat.writes(nb))))


def write(path: Path, nb: dict) -> None:
    path.write_text(json.dumps(nb, indent=1, ensure_ascii=False) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("notebooks", nargs="+", type=Path)
    p.add_argument("--fill", action="store_true", help="execute each notebook first, to store fresh reference outputs")
    a = p.parse_args(argv)
    for path in a.notebooks:
        if a.fill:
            fill(path)
        else:
            write(path, strip(json.loads(path.read_text())))
        print(f"{path}: {problems(json.loads(path.read_text())) or 'clean'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
