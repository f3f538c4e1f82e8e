"""``docs/results/test_suite.json`` from a log of the README's test command run with ``--durations=N``.

    (time python -m pytest tests notebooks --nbval-lax --durations=30) > LOG 2>&1
    python docs/test_timing.py LOG --commit COMMIT --cache empty > docs/results/test_suite.json
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path


def parse(text: str) -> dict:
    summary = re.findall(r"^=+ (.+?) in ([\d.]+)s", text, re.M)
    if not summary:
        raise SystemExit("no pytest summary line ('=== N passed ... in S s ===') in the log")
    counts_text, seconds = summary[-1]
    counts = {w: int(n) for n, w in re.findall(r"(\d+) (passed|failed|skipped|errors?|warnings?)", counts_text)}
    slow = [dict(seconds=float(s), phase=ph, test=t) for s, ph, t in re.findall(r"^([\d.]+)s (call|setup|teardown)\s+(.+?)\s*$", text, re.M)]
    real = re.search(r"^real\s+(\d+)m([\d.]+)s", text, re.M)
    nb = sum(x["seconds"] for x in slow if x["test"].startswith("notebooks/"))
    return dict(pytest_seconds=float(seconds), wall_seconds=None if not real else int(real[1]) * 60 + float(real[2]),
                counts=counts, slowest=slow, slowest_notebook_cells_seconds=round(nb, 1))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("log", type=Path)
    p.add_argument("--commit", required=True)
    p.add_argument("--cache", default="empty", help="the model cache the run started from")
    p.add_argument("--budget", default="0.25", help="PURPOSER_LITE_BUDGET of the run")
    a = p.parse_args(argv)
    out = dict(command="python -m pytest tests notebooks --nbval-lax", commit=a.commit, cache=a.cache,
               budget=a.budget, **parse(a.log.read_text()))
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
