"""The interactive panels of notebook 05, kept here so the notebook stays thin.

- :func:`sampler` picks a test room, an action and an object, and plays K conditioned samples in 3D
  (the interaction configuration for sit / lie / stand up, the locomotion one otherwise, optionally
  along an A* path to a random goal instead of the clip's own path);
- :func:`target_slider` slides a sit clip's target pose along its seat and plots where the samples
  end: the condition-following measurement of ``evaluate.condition_following``, by hand.
"""
from __future__ import annotations

import numpy as np

from data_synth.actions import ACTIONS
from data_synth.dataset import OBJECT_LABELS
from data_synth.frames import clip_to_world
from data_synth.navigation import OccupancyGrid, PathError

from .generate import clip_context, generate, move_target, path_to_goal, seat_axis

INTERACTION_ACTIONS = ("sit", "lie", "stand_up")


def _label(test, i) -> str:
    return f"{OBJECT_LABELS[int(test['object_label'][i])]} #{int(test['object_id'][i])}"


def sampler(ds, vq, gpts: dict, k: int = 3):
    """A panel (room, action, object, path, K, a button) that samples test clips' contexts in 3D."""
    import ipywidgets as w
    from IPython.display import display

    from data_synth.viewer import MotionViewer

    test = ds.test
    first_sit = int(test["scene_id"][(test["action"] == ACTIONS.index("sit")).nonzero()[0]])
    scene_box = w.Dropdown(options=ds.scene_ids("test"), value=first_sit, description="test room")
    action_box = w.Dropdown(options=ACTIONS, value="sit", description="action")
    object_box = w.Dropdown(description="object")
    path_box = w.ToggleButtons(options=["clip path", "A* to a random goal"], description="path")
    k_box = w.IntSlider(value=k, min=1, max=8, description="samples K")
    go = w.Button(description="sample", button_style="primary")
    out = w.Output()

    def clips_here():
        sel = (test["scene_id"] == scene_box.value) & (test["action"] == ACTIONS.index(action_box.value))
        return sel.nonzero().flatten().tolist()

    def refresh_objects(*_):
        labels = sorted({_label(test, i) for i in clips_here()})
        object_box.options = labels or ["(no clip of this action here)"]
        object_box.value = object_box.options[0]          # ipywidgets 8 leaves no selection after new options

    def run(_=None):
        with out:
            out.clear_output(wait=True)
            ids = [i for i in clips_here() if _label(test, i) == object_box.value]
            if not ids:
                print(f"room {scene_box.value} has no test clip of {action_box.value!r}; try another room or action")
                return
            i = ids[0]
            scene, frame = ds.scene(scene_box.value), test["frame"][i].tolist()
            cond, first = clip_context(ds, "test", i, vq)
            name = "interaction" if action_box.value in INTERACTION_ACTIONS else "locomotion"
            if name == "locomotion" and path_box.value != "clip path":
                grid = OccupancyGrid(scene)
                start = clip_to_world(test["root"][i, 0, :2], frame)
                try:
                    goal = grid.random_free_point(np.random.default_rng(k_box.value), reachable_from=start)
                    cond.path = path_to_goal(scene, frame, start, goal, cond.path.shape[1], grid=grid)
                    cond.goal = cond.path[:, -1]
                except PathError as e:
                    print("PathError:", e)
                    return
            root, rot6d = generate(gpts[name], vq, cond, k=k_box.value, observed=first, seed=k_box.value)
            ghost = (test["root"][i, -1], test["rot6d"][i, -1]) if name == "interaction" else None
            print(f"{name} configuration, test clip {i}: {action_box.value} {object_box.value}, K={k_box.value}")
            display(MotionViewer(scene, [(root[j], rot6d[j]) for j in range(len(root))], frame=frame, ghost=ghost,
                                 path=cond.path[0] if name == "locomotion" else None, walls=False).widget)

    scene_box.observe(refresh_objects, "value")
    action_box.observe(refresh_objects, "value")
    go.on_click(run)
    refresh_objects()
    run()
    return w.VBox([w.HBox([scene_box, action_box, object_box]), w.HBox([path_box, k_box, go]), out])


def target_slider(ds, vq, gpt, clip_i: int, k: int = 6, reach: float = 0.4):
    """A slider that moves test clip ``clip_i``'s target pose along its seat (``generate.seat_axis``)
    and plots where ``k`` samples end. Returns the panel and ``follow(shift_m)``, which samples one
    shift and returns how far the samples' mean end moved along the seat (m)."""
    import ipywidgets as w
    import matplotlib.pyplot as plt

    test = ds.test
    cond, first = clip_context(ds, "test", clip_i, vq)
    axis = seat_axis(ds, "test", clip_i)
    goal0 = cond.target.view(1, cond.target.shape[1], -1, 3)[0, -1, 0, :2]
    slide = w.FloatSlider(value=0.0, min=-reach, max=reach, step=0.05, description="along (m)", continuous_update=False)
    out = w.Output()

    def follow(shift: float):
        root, _ = generate(gpt, vq, move_target(cond, shift * axis), k=k, observed=first, seed=0)
        return root, float(((root[:, -1, :2].mean(0) - goal0) * axis).sum())

    def show(_=None):
        with out:
            out.clear_output(wait=True)
            root, moved_by = follow(slide.value)
            fig, ax = plt.subplots(figsize=(5, 5))
            pts, labs = test["points"][clip_i], test["point_labels"][clip_i]
            ax.scatter(pts[:, 0], pts[:, 1], s=2, c=labs, cmap="tab10", alpha=0.4)
            for r in root:
                ax.plot(r[:, 0], r[:, 1], lw=1, alpha=0.6)
                ax.plot(r[-1, 0], r[-1, 1], "o", ms=5)
            ax.plot(*goal0, "*", color="grey", ms=14)
            ax.plot(*(goal0 + slide.value * axis), "k*", ms=14)
            ax.set_aspect("equal"); ax.set_xlim(-2, 2); ax.set_ylim(-2, 2)
            ax.set_title(f"{OBJECT_LABELS[int(test['object_label'][clip_i])]}: target moved "
                         f"{100 * slide.value:+.0f} cm along the seat")
            plt.show()
            print(f"asked {100 * slide.value:+.0f} cm, the samples' mean end moved {100 * moved_by:+.1f} cm along the seat")

    slide.observe(show, "value")
    show()
    return w.VBox([slide, out]), (lambda shift: follow(shift)[1])
