"""The paper's Table 1 (conditioning ablation) and Table 2 (post-optimisation) on synthetic data::

    python -m purposer_lite.experiments table1 --out DIR --json [--budget full|small|tiny] [--data DIR]
    python -m purposer_lite.experiments table2 --out DIR --json [--budget ...]

Each writes ``DIR/tableN.csv`` and ``DIR/tableN.md`` (our numbers beside the paper's) and
prints the rows as JSON. Every row is trained with the same budget and seed and evaluated
on clips from the test rooms; models are cached by config (``--retrain`` trains anew), so
a second call, or notebook 08, reads the same models.

Table 1's rows (Sec. 4.2; all rows use the action label, "evaluated all together" over
every action): future stream; first pose; scene as feature (F) or prompt token (T);
target pose (P) or target position (XY); path. Row 9 is ours, not the paper's: row 8 with the
target pose also given as the auto-encoder's indices (``GPTConfig.target_code``) and odometry
(``GPTConfig.odometry``), i.e. the conditioning of ``GPTConfig.interaction()``; row 10 is row 6 with
odometry, the conditioning of ``GPTConfig.locomotion()``. Every row is trained the same way: on every clip,
with every step's loss weighted alike (``GPTTrainConfig``, past steps corrupted included). The demo's two
models differ from rows 9 and 10 in their training only: each trains on the clips of its own actions
(``GPTConfig.train_actions``), and the interaction model weights its last steps' loss up
(``GPTConfig.late_weight``); ``bench gpt`` measures those. (Row 9 with the late weights, at 18860a3's data:
target error 9.7 -> 7.9 cm and follow slope 0.91 -> 0.93, but contact 0.90 -> 0.87 and FD_static to the
reconstructions 0.036 -> 0.075 over every test clip; seed 1 alike.)
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from data_synth.checks import seed_arg
from data_synth.files import atomic_write, atomic_write_text, check_writable

from .gpt import GPTConfig


@dataclass(frozen=True)
class Row:
    row: int
    stream: bool
    first: bool
    scene: str          # "-", "F" or "T"
    target: str         # "-", "P" or "XY"
    path: bool
    config: dict = field(default_factory=dict)
    paper: tuple = ()   # NLL, APD markers, non-collision %, contact % (HUMANISE, Table 1); NaN: not in the paper
    note: str = ""

    def gpt_config(self) -> GPTConfig:
        return GPTConfig(action="prompt", **self.config)


def _ours(cfg: GPTConfig) -> dict:
    """The conditioning of one of our configurations as a Table 1 row (every row has the action prompt)."""
    base = GPTConfig()
    return {k: v for k, v in cfg.to_dict().items() if k != "action" and getattr(base, k) != v}


TABLE1 = (
    Row(1, False, False, "-", "-", False, {}, (0.86, 4.83, 55.73, 93.93)),
    Row(2, False, True, "-", "-", False, {}, (0.86, 4.09, 69.56, 92.68)),
    Row(3, False, True, "F", "-", False, dict(scene="feature"), (0.96, 4.08, 69.10, 93.10)),
    Row(4, False, True, "T", "-", False, dict(scene="prompt"), (0.87, 3.91, 70.19, 92.79)),
    Row(5, False, True, "T", "P", False, dict(scene="prompt", target="pose", target_via="prompt"), (0.62, 3.05, 71.64, 91.86)),
    Row(6, True, True, "T", "XY", True, dict(scene="prompt", path="stream", target="xy", target_via="stream"),
        (0.70, 5.91, 71.24, 92.59)),
    Row(7, True, True, "T", "P", True, dict(scene="prompt", path="stream", target="pose", target_via="stream"),
        (0.48, 3.02, 71.76, 94.15)),
    Row(8, True, True, "T", "P", False, dict(scene="prompt", target="pose", target_via="stream"),
        (0.42, 3.13, 73.28, 94.29)),
    Row(9, True, True, "T", "P+idx", False, _ours(GPTConfig.interaction(train_actions=(), late_weight=1.0)),
        (float("nan"),) * 4,
        note="ours: row 8 + the target pose as indices + odometry (the interaction model's conditioning, "
             "GPTConfig.interaction)"),
    Row(10, True, True, "T", "XY", True, _ours(GPTConfig.locomotion(train_actions=())), (float("nan"),) * 4,
        note="ours: row 6 + odometry (the locomotion model, GPTConfig.locomotion)"),
)

# Table 2: "first/last pose cond., scene prompt, but without action and path information" (PROX)
TABLE2_CONFIG = dict(scene="prompt", target="pose", target_via="stream")
TABLE2_PAPER = {False: (2.69, 2.06, 30.11, 95.23, 99.98), True: (2.69, 3.02, 29.76, 99.24, 99.96)}


@dataclass(frozen=True)
class Budget:
    gpt_steps: int
    max_clips: int | None      # test clips evaluated (None: all)
    apd_cases: int
    vq_steps: int | None = None     # None: the default (shared with the notebooks' cache)
    prior_steps: int | None = None
    post_steps: int | None = None

    def scaled(self) -> "Budget":
        """This budget with its step counts times ``training.budget_scale()`` (``$PURPOSER_LITE_BUDGET``:
        the test suite runs the notebooks' Table 1 and 2 at a share of their steps)."""
        from .training import budget

        s = lambda v: None if v is None else budget(v)
        return replace(self, gpt_steps=budget(self.gpt_steps), vq_steps=s(self.vq_steps), prior_steps=s(self.prior_steps),
                       post_steps=s(self.post_steps))


BUDGETS = {
    "full": Budget(gpt_steps=1800, max_clips=None, apd_cases=10),
    "small": Budget(gpt_steps=400, max_clips=200, apd_cases=5, post_steps=40),
    "notebook": Budget(gpt_steps=200, max_clips=100, apd_cases=4, post_steps=30),   # notebook 08
    "tiny": Budget(gpt_steps=30, max_clips=24, apd_cases=2, vq_steps=40, prior_steps=50, post_steps=5),  # smoke tests
}


def _models(ds, budget: Budget, progress: bool):
    from .pose_prior import PosePriorConfig, pretrained_pose_prior
    from .train_vq import VQTrainConfig, pretrained_vq

    vq_train = VQTrainConfig() if budget.vq_steps is None else replace(VQTrainConfig(), steps=budget.vq_steps)
    vq, vinfo = pretrained_vq(ds, train=vq_train, progress=progress)
    prior_cfg = PosePriorConfig() if budget.prior_steps is None else replace(PosePriorConfig(), steps=budget.prior_steps)
    prior, _ = pretrained_pose_prior(ds, prior_cfg, progress=progress)
    return vq, vinfo, prior


def _train(ds, vq, vinfo, cfg: GPTConfig, budget: Budget, seed: int, idx, retrain: bool, progress: bool, desc: str):
    from .train_gpt import GPTTrainConfig, pretrained_gpt

    train = GPTTrainConfig(steps=budget.gpt_steps, seed=seed)
    return pretrained_gpt(ds, vq, vinfo["path"], cfg, train, idx=idx, progress=progress, retrain=retrain, desc=desc)


def table1(ds, budget: Budget = BUDGETS["full"], seed: int = 0, retrain: bool = False, progress: bool = True,
           rows=TABLE1) -> list[dict]:
    """Train and evaluate every row; returns one dict per row (our metrics and the paper's)."""
    from .evaluate import condition_following, evaluate_gpt
    from .train_gpt import encode_split

    vq, vinfo, prior = _models(ds, budget, progress)
    idx, test_idx = encode_split(vq, ds.train), encode_split(vq, ds.test)
    out, trained = [], {}
    for r in rows:
        cfg = r.gpt_config()
        t0 = time.perf_counter()
        key = tuple(sorted(cfg.to_dict().items()))
        if key in trained:                        # rows 1 and 2 share a model: first pose is a test-time choice
            gpt, info = trained[key]
            info = dict(info, train_seconds=0.0, shared_with_row=info["row"])
        else:
            gpt, info = _train(ds, vq, vinfo, cfg, budget, seed, idx, retrain, progress, f"row {r.row}")
            info = dict(info, row=r.row)
            trained[key] = (gpt, info)
        ev = evaluate_gpt(gpt, vq, ds, idx=test_idx, first_pose=r.first, prior=prior, max_clips=budget.max_clips,
                          apd_cases=budget.apd_cases, seed=seed)
        follow = {}
        if cfg.target != "none":       # move the target (or goal and path end): does the motion follow? (evaluate.condition_following)
            fo = condition_following(gpt, vq, ds, seed=seed, first_pose=r.first, max_clips=budget.max_clips)
            key = "target_follow_" if cfg.target == "pose" else "goal_follow_"
            follow = dict(follow_slope=fo[key + "slope"], follow_lateral_cm=fo[key + "lateral_cm"])
        out.append(dict(row=r.row, stream=r.stream, first=r.first, scene=r.scene, target=r.target, path=r.path, note=r.note,
                        nll=ev["nll"], apd_markers=ev["apd_markers"], noncollision=ev["noncollision"],
                        contact_002=ev["contact_002"], contact_001=ev["contact_001"], apd=ev["apd"],
                        fd_static=ev["fd_static"], fd_static_recon=ev["fd_static_recon"], path_err_cm=ev["path_err_cm"],
                        target_err_cm=ev["target_err_cm_interactions"], foot_skate=ev["foot_skate"],
                        train_seconds=info.get("train_seconds", 0.0), cached=bool(info.get("cached")),
                        follow_slope=follow.get("follow_slope"), follow_lateral_cm=follow.get("follow_lateral_cm"),
                        seconds=time.perf_counter() - t0, test_clips=ev["samples"],
                        **_paper(r.paper)))
    return out


def _paper(p):
    """The paper's Table 1 values of a row (None where the row is not in the paper)."""
    if any(math.isnan(v) for v in p):
        return dict(paper_nll=None, paper_apd_markers=None, paper_noncollision=None, paper_contact=None)
    return dict(paper_nll=p[0], paper_apd_markers=p[1], paper_noncollision=p[2] / 100, paper_contact=p[3] / 100)


def table2(ds, budget: Budget = BUDGETS["full"], seed: int = 0, retrain: bool = False, progress: bool = True) -> list[dict]:
    """The same samples before and after the post-processing optimisation (contact within 1 cm, as in the paper)."""
    from .evaluate import _SplitView, diversity, evaluate_gpt, motion_metrics
    from .post_optim import PostOptConfig, optimise
    from .train_gpt import encode_split

    vq, vinfo, prior = _models(ds, budget, progress)
    idx, test_idx = encode_split(vq, ds.train), encode_split(vq, ds.test)
    gpt, info = _train(ds, vq, vinfo, GPTConfig(**TABLE2_CONFIG), budget, seed, idx, retrain, progress, "table 2")
    max_clips = budget.max_clips if budget.max_clips is not None else 200      # post-optimisation costs ~0.35 s a motion
    ev = evaluate_gpt(gpt, vq, ds, idx=test_idx, prior=prior, max_clips=max_clips, apd_cases=budget.apd_cases,
                      seed=seed, return_samples=True)
    s = ev.pop("_samples")
    data = {k: v[s["clips"]] for k, v in ds.test.items()}
    pcfg = PostOptConfig() if budget.post_steps is None else replace(PostOptConfig(), steps=budget.post_steps)
    root, rot, oinfo = optimise(ds, "test", s["clips"].tolist(), s["root"], s["rot6d"], pcfg, progress=progress)
    k = len(s["apd_root"]) // len(s["apd_clips"])
    apd_ids = s["apd_clips"].repeat_interleave(k).tolist()
    ar, aq, ainfo = optimise(ds, "test", apd_ids, s["apd_root"], s["apd_rot6d"], pcfg, progress=progress)
    after = motion_metrics(_SplitView(ds, ds.splits), "test", data, root, rot, None, prior, s["recon_rot6d"])
    after.update(diversity(ar, aq, len(s["apd_clips"]), k))
    rows = []
    for optim, m in ((False, ev), (True, after)):
        p = TABLE2_PAPER[optim]
        rows.append(dict(optim=optim, nll=ev["nll"], apd=m["apd"], fd_static=m["fd_static"],
                         fd_static_recon=m["fd_static_recon"], noncollision=m["noncollision"],
                         contact_001=m["contact_001"], contact_002=m["contact_002"], apd_markers=m["apd_markers"],
                         target_err_cm=m["target_err_cm_interactions"], foot_skate=m["foot_skate"], jerk=m["jerk"],
                         optim_seconds=(oinfo["seconds"] + ainfo["seconds"]) if optim else 0.0,
                         test_clips=len(s["clips"]), train_seconds=info["train_seconds"],
                         paper_nll=p[0], paper_apd=p[1], paper_fd_static=p[2], paper_noncollision=p[3] / 100,
                         paper_contact=p[4] / 100))
    return rows


def plot_table1(rows: list[dict], axes=None):
    """Our Table 1 beside the paper's: NLL, APD on markers, non-collision and contact per row."""
    import matplotlib.pyplot as plt
    import numpy as np

    cols = [("nll", "paper_nll", "NLL (lower is better)"), ("apd_markers", "paper_apd_markers", "APD markers"),
            ("noncollision", "paper_noncollision", "non-collision"), ("contact_002", "paper_contact", "contact (2 cm)")]
    if axes is None:
        _, axes = plt.subplots(1, 4, figsize=(15, 3))
    x = np.array([r["row"] for r in rows])
    for ax, (ours, paper, title) in zip(axes, cols):
        a = np.array([r[ours] for r in rows], float)
        b = np.array([np.nan if r[paper] is None else r[paper] for r in rows], float)
        ax.bar(x - 0.2, a, 0.4, label="synthetic (ours)")
        ax2 = ax.twinx() if ours in ("nll", "apd_markers") else ax     # different units: the paper's on its own axis
        ax2.bar(x + 0.2, b, 0.4, color="tab:orange", alpha=0.7, label="paper (HUMANISE)")
        if ours in ("noncollision", "contact_002"):
            lo = min(a.min(), np.nanmin(b))
            ax.set_ylim(max(0, lo - 0.05), 1.0)
        ax.set_title(title, fontsize=10)
        ax.set_xticks(x)
        ax.set_xlabel("Table 1 row")
    axes[0].legend(loc="upper left", fontsize=8)
    handles = axes[-1].get_legend_handles_labels()
    axes[-1].legend(*handles, loc="lower right", fontsize=8)
    return axes


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "✓" if v else "✗"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def write_table(rows: list[dict], out: Path, name: str, md_columns: list[tuple[str, str]], title: str) -> tuple[Path, Path]:
    """``rows`` to ``out/name.csv`` (every field) and ``out/name.md`` (chosen columns), atomically."""
    csv_path, md_path = out / f"{name}.csv", out / f"{name}.md"

    def write_csv(p):
        with open(p, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    atomic_write(csv_path, write_csv)
    lines = [f"# {title}", "", "| " + " | ".join(h for _, h in md_columns) + " |",
             "|" + "---|" * len(md_columns)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r[k]) for k, _ in md_columns) + " |")
    atomic_write_text(md_path, "\n".join(lines) + "\n")
    return csv_path, md_path


TABLE1_MD = [("row", "row"), ("stream", "stream"), ("first", "first"), ("scene", "scene"), ("target", "target"),
             ("path", "path"), ("nll", "NLL"), ("paper_nll", "paper NLL"), ("apd_markers", "APD mark. (m)"),
             ("paper_apd_markers", "paper APD mark."), ("noncollision", "non-coll."),
             ("paper_noncollision", "paper non-coll."), ("contact_002", "contact 2 cm"), ("paper_contact", "paper contact"),
             ("fd_static", "FD_static"), ("fd_static_recon", "FD_static to AE recon."), ("path_err_cm", "path err cm"), ("target_err_cm", "target err cm"),
             ("follow_slope", "follow slope"), ("follow_lateral_cm", "follow lateral cm"),
             ("train_seconds", "train s")]
TABLE2_MD = [("optim", "optim"), ("nll", "NLL"), ("paper_nll", "paper NLL"), ("apd", "APD (m)"), ("paper_apd", "paper APD"),
             ("fd_static", "FD_static"), ("paper_fd_static", "paper FD"), ("fd_static_recon", "FD to AE recon."), ("noncollision", "non-coll."),
             ("paper_noncollision", "paper non-coll."), ("contact_001", "contact 1 cm"), ("paper_contact", "paper contact"),
             ("foot_skate", "skate m/s"), ("jerk", "jerk m/frame³"), ("optim_seconds", "optim s")]


def main(argv=None, prog: str = "python -m purposer_lite.experiments") -> int:
    p = argparse.ArgumentParser(prog=prog,
                                description="Table 1 (conditioning ablation) and Table 2 (post-optimisation) on synthetic data")
    p.add_argument("table", choices=("table1", "table2"))
    p.add_argument("--out", required=True, help="directory for tableN.csv and tableN.md")
    p.add_argument("--data", default=None, help="dataset directory (default: the tiny preset, built if missing)")
    p.add_argument("--budget", default="full", choices=sorted(BUDGETS),
                   help="full: 1,800 GPT steps per row, every test clip; small: 400 steps, 200 clips; tiny: a smoke test")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--retrain", action="store_true", help="train every model anew instead of reading the cache")
    p.add_argument("--json", action="store_true", help="print the rows as one JSON object")
    a = p.parse_args(argv)
    from data_synth.dataset import DatasetError, load, load_or_build

    from .checkpoint import CheckpointError
    t0 = time.perf_counter()
    try:
        check_writable(a.out)                 # before the training, not after
        from .training import budget_scale
        budget_scale()                        # a bad $PURPOSER_LITE_BUDGET stops here, before the dataset
        ds = load(a.data) if a.data else load_or_build("tiny", progress=not a.json)
        budget = BUDGETS[a.budget]
        if a.table == "table1":
            rows = table1(ds, budget, a.seed, a.retrain, progress=not a.json)
            paths = write_table(rows, Path(a.out), "table1", TABLE1_MD,
                                f"Table 1 on synthetic data (budget {a.budget}, seed {a.seed}) beside the paper's HUMANISE numbers")
        else:
            rows = table2(ds, budget, a.seed, a.retrain, progress=not a.json)
            paths = write_table(rows, Path(a.out), "table2", TABLE2_MD,
                                f"Table 2 on synthetic data (budget {a.budget}, seed {a.seed}) beside the paper's PROX numbers")
    except (DatasetError, CheckpointError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    res = dict(table=a.table, budget=a.budget, seed=a.seed, total_seconds=round(time.perf_counter() - t0, 1),
               rows=[{k: (round(v, 5) if isinstance(v, float) else v) for k, v in r.items()} for r in rows],
               csv=str(paths[0]), md=str(paths[1]))
    if a.json:
        print(json.dumps(res))
    else:
        print(paths[1].read_text())
        print(f"wrote {paths[0]} and {paths[1]} in {res['total_seconds']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
