"""``python -m purposer_lite demo --out DIR [--commands "sit:chair,lie:bed"] [--seed S]``"""
import argparse
import sys

from data_synth.checks import seed_arg

from .training import budget_scale, device_arg


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m purposer_lite", description="purposer-lite: the main job")
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("demo", help="generate a long-term motion in a test room; write HTML, GIF and metrics")
    d.add_argument("--out", required=True, help="output directory")
    d.add_argument("--commands", default=None, help='comma-separated ACTION:OBJECT, e.g. "sit:chair,lie:bed"')
    d.add_argument("--seed", type=seed_arg, default=0)
    d.add_argument("--scene", type=int, default=None, help="test room id (default: one that has the objects)")
    d.add_argument("--device", type=device_arg, default=None, help="cpu or cuda (default: cuda when present)")
    d.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    from data_synth.dataset import DatasetError

    from .checkpoint import CheckpointError
    from .demo import DEFAULT_COMMANDS, run_demo
    from .long_term import CommandError
    try:
        budget_scale()                        # a bad $PURPOSER_LITE_BUDGET stops here, before any work
        res = run_demo(a.out, DEFAULT_COMMANDS if a.commands is None else a.commands, a.seed, a.scene, progress=not a.quiet,
                       log=(lambda *_: None) if a.quiet else print, device=a.device)
    except (CommandError, DatasetError, CheckpointError, ValueError, KeyError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"wrote {a.out}/motion.html, motion.gif, motion.bvh, metrics.json: {res['frames']} frames "
          f"({res['seconds_of_motion']} s), seam jump {res['seam_jump_cm']} cm "
          f"(dataset p99 {res['dataset_p99_jump_cm']} cm), non-collision {res['noncollision']}, "
          f"contact {res['contact']}, in {res['total_seconds']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
