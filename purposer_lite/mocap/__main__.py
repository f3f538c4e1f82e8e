"""``python -m purposer_lite.mocap``: real motion capture in and out.

    python -m purposer_lite.mocap import FILE_OR_DIR... --out DIR [--frames 64] [--stride 8] [--map NAME]
    python -m purposer_lite.mocap info FILE [--map NAME] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys

from data_synth.checks import positive_int, seed_arg


def main(argv=None, prog: str = "python -m purposer_lite.mocap") -> int:
    from .dataset import WindowConfig, import_dataset
    from .retarget import JOINT_MAPS, import_bvh, retarget_error

    ap = argparse.ArgumentParser(prog=prog, description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    im = sub.add_parser("import", help="write windows of BVH takes as a dataset folder")
    im.add_argument("inputs", nargs="+", help="BVH files, or folders searched for *.bvh")
    im.add_argument("--out", required=True, help="dataset folder to write")
    im.add_argument("--frames", type=positive_int, default=WindowConfig.frames, help="frames per window (30 fps)")
    im.add_argument("--stride", type=positive_int, default=WindowConfig.stride, help="frames between windows")
    im.add_argument("--map", default=None, choices=sorted(JOINT_MAPS), help="joint-name map (default: the best fit)")
    im.add_argument("--seed", type=seed_arg, default=0)
    inf = sub.add_parser("info", help="import one file and print what was read and how well it retargets")
    inf.add_argument("file")
    inf.add_argument("--map", default=None, choices=sorted(JOINT_MAPS))
    inf.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:
        if args.cmd == "import":
            out = import_dataset(args.inputs, args.out, WindowConfig(frames=args.frames, stride=args.stride),
                                 joint_map=args.map, seed=args.seed)
            man = json.loads((out / "manifest.json").read_text())
            print(json.dumps(dict(out=str(out), clips=man["clips"], sources=man["sources"]), indent=1))
        else:
            m = import_bvh(args.file, joint_map=args.map)
            res = dict(m.info, **retarget_error(m))
            print(json.dumps(res, indent=1) if args.json else
                  "\n".join(f"{k}: {v}" for k, v in res.items()))
    except (ValueError, OSError) as e:       # BVHError, RetargetError and missing files are ValueError / OSError
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
