"""Regenerate the README picture: ``python docs/make_figures.py`` (uses the tiny dataset cache)."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from data_synth import ACTIONS, load_or_build  # noqa: E402
from data_synth.frames import clip_to_world  # noqa: E402
from data_synth.navigation import OccupancyGrid  # noqa: E402
from data_synth.render import strobe  # noqa: E402
from data_synth.viewer import top_view  # noqa: E402

ds = load_or_build("tiny", progress=False)
sid = ds.scene_ids("test")[0]
scene = ds.scene(sid)
d = ds.test
idx = [i for i in range(len(d["scene_id"])) if int(d["scene_id"][i]) == sid]
fig = plt.figure(figsize=(13, 4.6))
ax0 = fig.add_subplot(1, 3, 1)
trajs = [clip_to_world(d["root"][i], d["frame"][i].tolist())[:, :2].numpy() for i in idx[:12]]
top_view(scene, OccupancyGrid(scene), trajectories=trajs, ax=ax0, title=f"test room {sid}: 12 clips (pelvis paths)")
for k, action in enumerate(("sit", "lie")):
    i = next(i for i in idx if ACTIONS[int(d["action"][i])] == action)
    c = ds.clip("test", i)
    ax = fig.add_subplot(1, 3, 2 + k, projection="3d")
    strobe(scene, [(c["root"], c["rot6d"])], frames=(0, 24, 44, 63), frame=c["frame"].tolist(), ax=ax,
           bounds=1.4, title=f"{action} on the {c['object_name']} (frames 0, 24, 44, 63)", azim=-130 + 100 * k)
fig.tight_layout()
fig.savefig("docs/overview.png", dpi=80)
print("wrote docs/overview.png")
