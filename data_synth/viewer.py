"""The viewer every notebook uses: a room, its point cloud and animated bodies in 3D
(pythreejs inside ipywidgets, with Play and a frame slider), and a matplotlib top view.

Bodies are drawn as the same capsules the physics metrics use (``body_surface.py``):
each capsule is a small rigid mesh carried by one joint frame, so a whole motion is
posed once, up front, and a frame change only swaps one vertex array.
"""
from __future__ import annotations

import numpy as np
import torch
import trimesh

from .body_surface import CAPSULES
from .scene import POINT_LABELS, Scene
from .skeleton import JOINT_INDEX, NUM_JOINTS, motion_fk

COLORS = {"floor": "#d8d4cc", "wall": "#bfc6cc", "chair": "#c0803a", "couch": "#4f7cac", "bed": "#8f6bb3",
          "table": "#8c6d4f", "desk": "#6d8c4f", "cabinet": "#9a9a9a", "none": "#cccccc"}
BODY_COLORS = ("#e4572e", "#17bebb", "#ffc914", "#76b041", "#2e86ab", "#a23b72", "#f18f01", "#5d576b")


# ---------------------------------------------------------------------------------------------
# posing bodies


def _to_tensor(x):
    return x if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x), dtype=torch.float32)


def pose_motion(root, rot6d):
    """``root (T, 3)``, ``rot6d (T, J, 6)`` -> joints ``(T, J, 3)`` and global rotations ``(T, J, 3, 3)``."""
    root, rot6d = _to_tensor(root).float(), _to_tensor(rot6d).float()
    if root.dim() == 1:
        root, rot6d = root[None], rot6d[None]
    if rot6d.shape[-2:] != (NUM_JOINTS, 6) or root.shape[:-1] != rot6d.shape[:-2]:
        raise ValueError(f"expected root (T, 3) and rot6d (T, {NUM_JOINTS}, 6), got {tuple(root.shape)} and "
                         f"{tuple(rot6d.shape)}")
    return motion_fk(root, rot6d)


def capsule_mesh(cap):
    """A capsule's triangle mesh in the frame of the joint that carries it: ``(verts, normals, faces)``."""
    a, b = np.array(cap.a), np.array(cap.b)
    length = float(np.linalg.norm(b - a))
    m = trimesh.creation.capsule(height=max(length, 1e-4), radius=cap.radius, count=[8, 8])
    # trimesh's capsule runs along z from 0 to height: align it with a -> b
    axis = (b - a) / length if length > 1e-6 else np.array([0.0, 0.0, 1.0])
    R = trimesh.geometry.align_vectors([0, 0, 1], axis)[:3, :3]
    return m.vertices @ R.T + a, m.vertex_normals @ R.T, m.faces


def _capsule_template():
    verts, normals, faces, joint = [], [], [], []
    offset = 0
    for cap in CAPSULES:
        v, n, f = capsule_mesh(cap)
        verts.append(v)
        normals.append(n)
        faces.append(f + offset)
        joint.append(np.full(len(v), JOINT_INDEX[cap.joint]))
        offset += len(v)
    return np.concatenate(verts), np.concatenate(normals), np.concatenate(faces), np.concatenate(joint)


_TEMPLATE = None


def body_mesh_frames(joints: torch.Tensor, grot: torch.Tensor):
    """Capsule-body vertices and normals for every frame: ``(T, V, 3)`` each, plus faces ``(F, 3)``."""
    global _TEMPLATE
    if _TEMPLATE is None:
        _TEMPLATE = _capsule_template()
    v, n, f, j = _TEMPLATE
    R = grot[:, j].numpy()                                   # (T, V, 3, 3)
    p = joints[:, j].numpy()
    verts = p + np.einsum("tvij,vj->tvi", R, v)
    norms = np.einsum("tvij,vj->tvi", R, n)
    return verts.astype(np.float32), norms.astype(np.float32), f.astype(np.uint32)


# ---------------------------------------------------------------------------------------------
# 3D view


def _mesh_widget(mesh: trimesh.Trimesh, color: str, opacity: float = 1.0):
    import pythreejs as p3

    geom = p3.BufferGeometry(attributes={
        "position": p3.BufferAttribute(np.asarray(mesh.vertices, np.float32), normalized=False),
        "normal": p3.BufferAttribute(np.asarray(mesh.vertex_normals, np.float32), normalized=False),
        "index": p3.BufferAttribute(np.asarray(mesh.faces, np.uint32).ravel(), normalized=False)})
    mat = p3.MeshLambertMaterial(color=color, transparent=opacity < 1, opacity=opacity)
    return p3.Mesh(geometry=geom, material=mat)


def _transform_mesh(mesh: trimesh.Trimesh, frame):
    """A copy of a world mesh expressed in a clip frame ``(x0, y0, yaw0)``."""
    m = mesh.copy()
    if frame is not None:
        x0, y0, yaw = (float(v) for v in frame)
        T = trimesh.transformations.rotation_matrix(-yaw, [0, 0, 1]) @ trimesh.transformations.translation_matrix([-x0, -y0, 0])
        m.apply_transform(T)
    return m


class MotionViewer:
    """Room + point cloud + animated capsule bodies, with Play and a frame slider.

    Args:
        scene: a :class:`~data_synth.scene.Scene` (or None for an empty floor).
        motions: list of ``(root (T,3), rot6d (T,J,6))`` pairs, all of the same T.
        frame: clip frame ``(x0, y0, yaw0)`` when the motions are canonical clip coordinates.
        points, point_labels: an optional point cloud ``(N, 3)`` (already in the motions' frame).
        ghost: optional static pose ``(root (3,), rot6d (J,6))`` drawn transparent (a target pose).
        path: optional ``(P, 2)`` polyline drawn on the floor.
    """

    def __init__(self, scene: Scene | None = None, motions=(), frame=None, points=None, point_labels=None,
                 ghost=None, path=None, colors=BODY_COLORS, width: int = 720, height: int = 440,
                 walls: bool = True, fps: int = 30):
        import ipywidgets as w
        import pythreejs as p3

        self.bodies = []
        T = None
        for root, rot6d in motions:
            joints, grot = pose_motion(root, rot6d)
            if T is not None and len(joints) != T:
                raise ValueError(f"all motions must have the same number of frames, got {T} and {len(joints)}")
            T = len(joints)
            self.bodies.append((joints.numpy(),) + body_mesh_frames(joints, grot))
        self.T = T or 1
        children = [p3.AmbientLight(intensity=0.55)]
        sun = p3.DirectionalLight(position=[3, -4, 6], intensity=0.6)
        children.append(sun)
        meshes = []
        if scene is not None:
            for m in scene.room_meshes():
                if m.metadata["label"] == "wall" and not walls:
                    continue
                meshes.append((m, COLORS[m.metadata["label"]], 0.25 if m.metadata["label"] == "wall" else 1.0))
            for o, m in zip(scene.objects, scene.furniture_meshes()):
                meshes.append((m, COLORS[o.label], 1.0))
        else:
            floor = trimesh.creation.box(extents=(6, 6, 0.02), transform=trimesh.transformations.translation_matrix([0, 0, -0.01]))
            meshes.append((floor, COLORS["floor"], 1.0))
            frame = None
        for m, color, op in meshes:
            children.append(_mesh_widget(_transform_mesh(m, frame), color, op))
        if points is not None:
            pts = np.asarray(_to_tensor(points), np.float32).reshape(-1, 3)
            labels = np.zeros(len(pts), int) if point_labels is None else np.asarray(_to_tensor(point_labels)).astype(int)
            cols = np.array([_hex_rgb(COLORS[POINT_LABELS[i]]) for i in labels], np.float32) * 0.8
            g = p3.BufferGeometry(attributes={"position": p3.BufferAttribute(pts, normalized=False),
                                              "color": p3.BufferAttribute(cols, normalized=False)})
            children.append(p3.Points(geometry=g, material=p3.PointsMaterial(size=0.035, vertexColors="VertexColors")))
        if path is not None:
            pth = np.asarray(_to_tensor(path), np.float32)
            pth = np.concatenate([pth[:, :2], np.full((len(pth), 1), 0.012, np.float32)], 1)
            g = p3.BufferGeometry(attributes={"position": p3.BufferAttribute(pth, normalized=False)})
            children.append(p3.Line(geometry=g, material=p3.LineBasicMaterial(color="#1b9e3e", linewidth=3)))
        if ghost is not None:
            gj, gr = pose_motion(*ghost)
            v, n, f = body_mesh_frames(gj, gr)
            gm = trimesh.Trimesh(v[0], f, process=False)
            children.append(_mesh_widget(gm, "#33cc66", 0.35))
        self._geoms = []
        for k, (joints, verts, norms, faces) in enumerate(self.bodies):
            g = p3.BufferGeometry(attributes={
                "position": p3.BufferAttribute(verts[0], normalized=False),
                "normal": p3.BufferAttribute(norms[0], normalized=False),
                "index": p3.BufferAttribute(faces.ravel(), normalized=False)})
            children.append(p3.Mesh(geometry=g, material=p3.MeshLambertMaterial(color=colors[k % len(colors)])))
            self._geoms.append(g)
        centre = self._focus(scene, frame)
        # The camera orbits the world origin: pythreejs' OrbitControls aims the camera at (0, 0, 0) when
        # it is created and only looks at its `target` after the first drag (pythreejs issue #308), so
        # the room is shifted to put the point of interest at the origin instead.
        focus = [float(centre[0]), float(centre[1]), 0.5]
        lights, things = children[:2], children[2:]
        self.content = p3.Group(children=things, position=[-v for v in focus])
        eye = [-3.5, -4.5, 3.5]
        cam = p3.PerspectiveCamera(position=eye, up=[0, 0, 1], fov=45, aspect=width / height, children=[],
                                   quaternion=look_at_quaternion(eye, [0.0, 0.0, 0.0]))
        self.controls = p3.OrbitControls(controlling=cam, target=[0.0, 0.0, 0.0])
        self.scene3d = p3.Scene(children=lights + [self.content], background="#f4f4f0")
        self.renderer = p3.Renderer(camera=cam, scene=self.scene3d, controls=[self.controls], width=width,
                                    height=height, antialias=True)
        self.slider = w.IntSlider(value=0, min=0, max=self.T - 1, description="frame", continuous_update=True)
        self.play = w.Play(value=0, min=0, max=self.T - 1, interval=int(1000 / fps), description="Play")
        w.jslink((self.play, "value"), (self.slider, "value"))
        self.slider.observe(lambda ch: self.set_frame(ch["new"]), names="value")
        self.widget = w.VBox([self.renderer, w.HBox([self.play, self.slider])])

    def _focus(self, scene, frame):
        if self.bodies:
            return self.bodies[0][0][:, 0].mean(0)
        if scene is not None and frame is None:
            return np.array([scene.size[0] / 2, scene.size[1] / 2, 0])
        return np.zeros(3)

    def set_frame(self, t: int):
        t = int(min(max(t, 0), self.T - 1))
        for g, (_, verts, norms, _) in zip(self._geoms, self.bodies):
            g.attributes["position"].array = verts[t]
            g.attributes["normal"].array = norms[t]
        if self.slider.value != t:
            self.slider.value = t

    def _ipython_display_(self):
        from IPython.display import display

        display(self.widget)


def look_at_quaternion(eye, target, up=(0.0, 0.0, 1.0)) -> tuple:
    """The three.js camera orientation ``(x, y, z, w)`` that looks from ``eye`` at ``target``
    with ``up`` pointing up (a camera looks down its local -z axis, local +y up)."""
    from scipy.spatial.transform import Rotation

    z = np.asarray(eye, float) - np.asarray(target, float)
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return tuple(float(v) for v in Rotation.from_matrix(np.stack([x, y, z], 1)).as_quat())


def _hex_rgb(h: str):
    h = h.lstrip("#")
    return [int(h[i:i + 2], 16) / 255 for i in (0, 2, 4)]


def clip_viewer(ds, split: str, i: int, **kw) -> MotionViewer:
    """A viewer of clip ``i`` of a :class:`~data_synth.dataset.SyntheticDataset` split, in its room."""
    c = ds.clip(split, i)
    kw.setdefault("points", c["points"])
    kw.setdefault("point_labels", c["point_labels"])
    kw.setdefault("path", c["path"])
    return MotionViewer(ds.scene(int(c["scene_id"])), [(c["root"], c["rot6d"])], frame=c["frame"].tolist(), **kw)


# ---------------------------------------------------------------------------------------------
# top view


def top_view(scene: Scene, grid=None, paths=(), trajectories=(), ax=None, labels: bool = True, title=None):
    """Bird's-eye view: occupancy (if a grid is given), furniture footprints, paths, pelvis trajectories.

    paths / trajectories: lists of ``(N, 2)`` arrays in room coordinates.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from .scene import _rect_corners

    if ax is None:
        _, ax = plt.subplots(figsize=(5, 5 * scene.size[1] / scene.size[0]))
    if grid is not None:
        ax.imshow(grid.blocked.T, origin="lower", extent=(0, scene.size[0], 0, scene.size[1]), cmap="Greys",
                  alpha=0.25, interpolation="nearest")
    ax.add_patch(Polygon([[0, 0], [scene.size[0], 0], [scene.size[0], scene.size[1]], [0, scene.size[1]]],
                         fill=False, lw=2, ec="k"))
    for o in scene.objects:
        corners = _rect_corners(o.x, o.y, o.yaw, *o.item.footprint)
        ax.add_patch(Polygon(corners, fc=COLORS[o.label], ec="k", alpha=0.85))
        front = np.array([o.x, o.y]) + o.item.footprint[0] * np.array([np.cos(o.yaw), np.sin(o.yaw)])
        ax.plot(*np.stack([[o.x, o.y], front]).T, color="k", lw=0.8)
        if labels:
            ax.text(o.x, o.y, f"{o.label}\n#{o.id}", ha="center", va="center", fontsize=7)
    for p in paths:
        p = np.asarray(p)
        ax.plot(p[:, 0], p[:, 1], "--", color="#1b9e3e", lw=1.5, marker=".", ms=4)
    for k, tr in enumerate(trajectories):
        tr = np.asarray(tr)
        c = BODY_COLORS[k % len(BODY_COLORS)]
        ax.plot(tr[:, 0], tr[:, 1], color=c, lw=2)
        ax.plot(*tr[0], "o", color=c)
        ax.plot(*tr[-1], "s", color=c)
    ax.set_xlim(-0.2, scene.size[0] + 0.2)
    ax.set_ylim(-0.2, scene.size[1] + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"scene {scene.id}")
    return ax
