"""Static matplotlib renders of rooms and bodies (pictures for READMEs, GIFs, reports).

The interactive view is ``viewer.py``; this one draws the same meshes with
matplotlib's 3D axes, so it works headless and writes PNG / GIF files.
"""
from __future__ import annotations

import numpy as np

from .viewer import BODY_COLORS, COLORS, _transform_mesh, body_mesh_frames, pose_motion


def draw_scene(ax, scene, frame=None, walls: bool = False):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    meshes = [(m, COLORS[m.metadata["label"]]) for m in scene.room_meshes()
              if walls or m.metadata["label"] == "floor"]
    meshes += [(m, COLORS[o.label]) for o, m in zip(scene.objects, scene.furniture_meshes())]
    for m, color in meshes:
        m = _transform_mesh(m, frame)
        ax.add_collection3d(Poly3DCollection(m.vertices[m.faces], facecolors=color, edgecolors=color, linewidths=0,
                                             alpha=0.35 if m.metadata.get("label") == "floor" else 0.9, shade=True),
                            autolim=False)


def draw_body(ax, verts, faces, color, alpha=1.0):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    ax.add_collection3d(Poly3DCollection(verts[faces], facecolors=color, edgecolors=color, linewidths=0, alpha=alpha, shade=True), autolim=False)


def strobe(scene, motions, frames=(0, 20, 40, 63), frame=None, ax=None, elev=35, azim=-60, title=None,
           bounds=None):
    """Several frames of each motion in one 3D picture. motions: list of (root, rot6d)."""
    import matplotlib.pyplot as plt

    if ax is None:
        fig = plt.figure(figsize=(7, 5))
        ax = fig.add_subplot(projection="3d")
    ax.computed_zorder = False   # draw bodies over the furniture (mplot3d depth sorting is per collection)
    if scene is not None:
        draw_scene(ax, scene, frame)
    centre = []
    for k, (root, rot6d) in enumerate(motions):
        joints, grot = pose_motion(root, rot6d)
        verts, _, faces = body_mesh_frames(joints, grot)
        fr = [f for f in frames if f < len(verts)]
        for i, t in enumerate(fr):
            draw_body(ax, verts[t], faces, BODY_COLORS[k % len(BODY_COLORS)], alpha=0.35 + 0.65 * (i + 1) / len(fr))
        centre.append(joints[:, 0].numpy().mean(0))
    c = np.mean(centre, 0) if centre else np.zeros(3)
    r = bounds or 2.0
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(0, 2 * r * 0.6)
    ax.set_box_aspect((1, 1, 0.6))
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    if title:
        ax.set_title(title)
    return ax
