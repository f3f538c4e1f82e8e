"""Command line: ``python -m data_synth build|stats``."""
from __future__ import annotations

import argparse
import json
import sys

from .checks import positive_int, seed_arg
from .dataset import PRESETS, DatasetError, build, is_built, load


def _cmd_build(a) -> int:
    cached = not a.force and is_built(a.out, a.preset, a.seed)
    out = build(a.out, a.preset, a.seed, workers=a.workers, progress=not a.quiet, force=a.force)
    ds = load(out)
    how = "reused the cached build" if cached else f"built in {ds.build_info.get('build_seconds', 0):.1f} s"
    print(f"dataset {a.preset} (seed {a.seed}): {len(ds)} clips in {out} ({how})")
    return 0


def _cmd_stats(a) -> int:
    from .stats import dataset_stats

    ds = load(a.dir, verify=True)
    s = dataset_stats(ds, progress=not a.json)
    if a.json:
        print(json.dumps(s))
    else:
        for k, v in s.items():
            print(f"{k:>24}: {v}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m data_synth", description="Synthetic scenes and motions for purposer-lite.")
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="build a dataset (reused if one with the same config is there)")
    b.add_argument("--out", required=True, help="dataset directory")
    b.add_argument("--preset", default="tiny", choices=sorted(PRESETS), help="dataset size (default: tiny)")
    b.add_argument("--seed", type=seed_arg, default=0)
    b.add_argument("--workers", type=positive_int, default=None, help="processes (default: all cores)")
    b.add_argument("--force", action="store_true", help="rebuild even if a matching dataset exists")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    s = sub.add_parser("stats", help="ground-truth statistics of a dataset")
    s.add_argument("dir")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    a = p.parse_args(argv)
    if a.cmd == "build" and a.workers is not None and a.workers < 1:
        p.error(f"--workers must be >= 1, got {a.workers}")
    try:
        return {"build": _cmd_build, "stats": _cmd_stats}[a.cmd](a)
    except (DatasetError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
