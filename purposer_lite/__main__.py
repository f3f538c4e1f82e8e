"""The one command line: ``python -m purposer_lite COMMAND ...``.

``demo --out DIR [--commands "sit:chair,lie:bed"] [--seed S]`` is the main job; ``train``, ``bench``, ``table``
and ``mocap`` hand the rest of the line to the stage's own command line (``python -m purposer_lite.train`` and
the others keep working as before, for scripts that call them)."""
import argparse
import importlib
import sys

from data_synth.checks import seed_arg

from .training import budget_scale, device_arg


# COMMAND: (the module whose main(argv, prog) runs it, what it does)
COMMANDS = {
    "train": ("purposer_lite.train", "train one stage: the auto-encoder, a GPT or the target model (torchrun-ready)"),
    "bench": ("purposer_lite.bench", "benchmarks that print measured JSON: vq, gpt, sample, long, mocap"),
    "table": ("purposer_lite.experiments", "the paper's tables: table1, table2"),
    "mocap": ("purposer_lite.mocap.__main__", "real motion: read a BVH take, import takes as a dataset"),
}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in COMMANDS:
        module = importlib.import_module(COMMANDS[argv[0]][0])
        return module.main(argv[1:], prog=f"python -m purposer_lite {argv[0]}")
    p = argparse.ArgumentParser(prog="python -m purposer_lite", description="purposer-lite: the main job and the "
                                "stages' commands (python -m purposer_lite COMMAND --help)")
    sub = p.add_subparsers(dest="cmd", required=True)
    for name, (_, what) in COMMANDS.items():
        sub.add_parser(name, help=what, add_help=False)      # listed in --help; run above, never parsed here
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
