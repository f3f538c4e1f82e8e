"""Notebook helpers: a live loss curve fed by a training loop's ``on_step`` hook."""
from __future__ import annotations

import math


class LiveLoss:
    """``plot = LiveLoss(); train(..., on_step=plot); plot.show()``: redraws every ``every`` steps.

    Works headless (no redraw happens without a display) and keeps the values in
    ``self.history`` (a dict of lists) for later plots.
    """

    def __init__(self, keys=("loss",), every: int = 50, title: str = "training loss", log: bool = True):
        import ipywidgets as w

        self.keys, self.every, self.title, self.log = tuple(keys), every, title, log
        self.history = {k: [] for k in self.keys}
        self.out = w.Output()

    def __call__(self, step: int, losses: dict):
        for k in self.keys:
            if k in losses:
                self.history[k].append(float(losses[k]))
        if (step + 1) % self.every == 0:
            self.draw()

    def draw(self):
        import matplotlib.pyplot as plt

        with self.out:
            self.out.clear_output(wait=True)
            fig, ax = plt.subplots(figsize=(7, 3))
            for k, v in self.history.items():
                if v:
                    ax.plot(v, label=k, lw=1)
            if self.log and any(v and min(v) > 0 for v in self.history.values()):
                ax.set_yscale("log")
            ax.set_xlabel("step")
            ax.set_title(self.title)
            ax.legend()
            plt.show()
            last = {k: v[-1] for k, v in self.history.items() if v and math.isfinite(v[-1])}
            print("  ".join(f"{k} {v:.4g}" for k, v in last.items()))

    def _ipython_display_(self):
        from IPython.display import display

        display(self.out)
