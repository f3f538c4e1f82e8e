"""Time every notebook in full mode, in reading order, the way CI runs them (one shared cache).

    PURPOSER_LITE_CACHE=/tmp/fresh python docs/time_notebooks.py [notebooks/0*.ipynb ...]

Each notebook is executed top to bottom by a fresh kernel (nbclient); the script prints a
Markdown table of wall-clock seconds. With an empty cache the first notebook that needs a
dataset or a model builds or trains it, so the order matters: this is the order of the README.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient


def main(argv: list[str]) -> int:
    root = Path(__file__).resolve().parents[1] / "notebooks"
    paths = [Path(p) for p in argv] or sorted(root.glob("*.ipynb"))
    rows = []
    for path in paths:
        nb = nbformat.read(path, as_version=4)
        t0 = time.perf_counter()
        NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
        rows.append((path.stem, time.perf_counter() - t0))
        print(f"{path.stem}: {rows[-1][1]:.0f} s", file=sys.stderr, flush=True)
    print("| notebook | seconds |\n|---|---|")
    for name, s in rows:
        print(f"| `{name}` | {s:.0f} |")
    print(f"| total | {sum(s for _, s in rows):.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
