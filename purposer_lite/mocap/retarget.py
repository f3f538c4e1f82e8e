"""Real motion onto our body: a BVH take retargeted to the 22-joint skeleton, and any motion of ours
written back out as BVH.

Import, step by step (:func:`import_bvh`):

1. the file is read (:mod:`.bvh`), its joints matched to ours by a joint-name map (built-in maps for the
   CMU, Mixamo and LAFAN1 namings, or your own ``{our_joint: their_joint}``), and resampled to 30 fps:
   root translation linearly, every local rotation by spherical linear interpolation;
2. forward kinematics in the file's units and axes, then into ours (x forward, y left, z up): a y-up
   file is turned so that its up axis becomes z (its +z, where BVH characters face, becomes our +x);
3. the source is scaled to our body's size: by the ratio of our leg length (pelvis -> hip -> knee ->
   ankle) to the source's, in the rest pose, so the file's length unit (cm, inches, CMU's units, metres)
   does not matter and the source's strides fit our legs (a planted foot stays planted);
4. the rotations are solved joint by joint, from the pelvis out, so that **every bone keeps the source's
   direction and takes our length**:
   - a joint with two or more matched children (the pelvis: spine and both hips; the upper spine when
     the collars are matched) gets the rotation that best turns our rest bones onto the source's bone
     directions (Kabsch / orthogonal Procrustes, one SVD per frame);
   - a joint with one matched child turns its bone onto the source's bone by the smallest rotation
     from a reference that carries the twist about the bone: the source's own rotation of that bone
     times a fixed rest correction (the smallest rotation from our rest bone to the source's rest bone;
     CMU's rest pose has its arms down and legs apart, ours is a T-pose);
   - a joint with no matched child (head, toes, wrists) copies the source joint's rotation, with its
     parent's rest correction; an unmatched joint (CMU has no collar bone) stays rigid with its parent
     unless it has matched children, which then aim it;
5. the pelvis goes where the scaled source pelvis goes, and the whole motion is lifted so that the feet
   touch the floor (``floor="feet"``: the 10th percentile over frames of the lowest foot joint's height
   above where it is when standing is made zero) or left as the file has it (``floor="keep"``).

What comes out is our motion representation: root ``(T, 3)``, rot6d ``(T, 22, 6)`` and joints ``(T, 22, 3)``
(forward kinematics of the two), at 30 fps in metres, z up. Bone lengths change, so joints move: the
``retarget_err_cm`` of :func:`retarget_error` says by how much, joint by joint.

Export (:func:`export_bvh`) writes our skeleton under Mixamo's joint names (a ``Hips`` root), y up as BVH
tools expect, ZYX channels unless told otherwise, 30 fps, metres; Blender's BVH importer reads it, and
:func:`import_bvh` reads it back to the same joints (tests check 1e-4 m).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

from data_synth.checks import check_motion
from data_synth.locomotion import FPS   # the data's frame rate: takes are resampled to it
from data_synth.rotations import matrix_to_rot6d, rot6d_to_matrix
from data_synth.skeleton import (ANKLE_HEIGHT, JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS, REST_OFFSETS,
                                 forward_kinematics, rest_joints)

from .bvh import BVH, BVHError, ORDERS, matrix_to_euler, read_bvh, write_bvh
from .bvh import forward_kinematics as bvh_forward_kinematics

FOOT_REST_HEIGHT = {"left_ankle": ANKLE_HEIGHT, "right_ankle": ANKLE_HEIGHT,   # standing on the floor
                    "left_foot": ANKLE_HEIGHT - 0.05, "right_foot": ANKLE_HEIGHT - 0.05}

# Our joints that every map must match: without them the body's pose is not defined.
REQUIRED = ("pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
            "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist")


def _sided(d: dict) -> dict:
    """Expand ``{'{s}_hip': '{S}Hip'}`` into both sides (``{s}``: left/right, ``{S}``: Left/Right, ``{l}``: L/R)."""
    out = {}
    for ours, theirs in d.items():
        if "{s}" in ours:
            for s, S, l in (("left", "Left", "L"), ("right", "Right", "R")):
                out[ours.format(s=s)] = None if theirs is None else theirs.format(S=S, l=l)
        else:
            out[ours] = theirs
    return out


# Built-in joint-name maps, ours -> theirs (None: the file has no such joint; see step 4 above).
# ``NAME_end`` is the End Site of joint NAME. CMU's joints sit where its skeleton has them, not where ours
# has the joint of the same name: its "Neck" is the base of the neck (our spine3's height), its "Head"
# the base of the skull (our neck), the top of its head the End Site.
JOINT_MAPS: dict[str, dict] = {
    # the CMU take in ../shared/mocap (bvh11's test file): lowerback, Chest, Chest2, lowerneck, lhand ...
    "cmu_bvh11": _sided({
        "pelvis": "Hips", "{s}_hip": "{S}Hip", "{s}_knee": "{S}Knee", "{s}_ankle": "{S}Ankle", "{s}_foot": "{S}Toe",
        "spine1": "Chest", "spine2": "Chest2", "spine3": "Neck", "neck": "Head", "head": "Head_end",
        "{s}_collar": None, "{s}_shoulder": "{S}Shoulder", "{s}_elbow": "{S}Elbow", "{s}_wrist": "{S}Wrist"}),
    # the common CMU conversion (cgspeed): the same layout under other names (LowerBack, Spine, Spine1, Neck,
    # Neck1, Head; LeftShoulder is CMU's clavicle, at the spine, LeftArm the shoulder joint)
    "cmu": _sided({
        "pelvis": "Hips", "{s}_hip": "{S}UpLeg", "{s}_knee": "{S}Leg", "{s}_ankle": "{S}Foot",
        "{s}_foot": "{S}ToeBase", "spine1": "Spine", "spine2": "Spine1", "spine3": "Neck1", "neck": "Head",
        "head": "Head_end", "{s}_collar": None, "{s}_shoulder": "{S}Arm", "{s}_elbow": "{S}ForeArm",
        "{s}_wrist": "{S}Hand"}),
    # Mixamo (a "mixamorig:" prefix is ignored) and our own export
    "mixamo": _sided({
        "pelvis": "Hips", "{s}_hip": "{S}UpLeg", "{s}_knee": "{S}Leg", "{s}_ankle": "{S}Foot",
        "{s}_foot": "{S}ToeBase", "spine1": "Spine", "spine2": "Spine1", "spine3": "Spine2", "neck": "Neck",
        "head": "Head", "{s}_collar": "{S}Shoulder", "{s}_shoulder": "{S}Arm", "{s}_elbow": "{S}ForeArm",
        "{s}_wrist": "{S}Hand"}),
    # LAFAN1 (Ubisoft La Forge)
    "lafan1": _sided({
        "pelvis": "Hips", "{s}_hip": "{S}UpLeg", "{s}_knee": "{S}Leg", "{s}_ankle": "{S}Foot", "{s}_foot": "{S}Toe",
        "spine1": "Spine", "spine2": "Spine1", "spine3": "Spine2", "neck": "Neck", "head": "Head",
        "{s}_collar": "{S}Shoulder", "{s}_shoulder": "{S}Arm", "{s}_elbow": "{S}ForeArm",
        "{s}_wrist": "{S}Hand"}),
}
EXPORT_NAMES = dict(JOINT_MAPS["mixamo"])       # what export_bvh calls our joints


class RetargetError(ValueError):
    """A BVH whose joints cannot be matched to our body."""


def _norm_name(name: str) -> str:
    return name.split(":")[-1].replace(" ", "").lower()


def resolve_map(bvh: BVH, joint_map=None) -> tuple[str, dict]:
    """``(map name, {our joint index: source joint index or None})`` for ``bvh`` (End Sites are numbered
    after the joints, in the order of the joints that carry them: see :func:`_with_end_sites`).

    ``joint_map``: a built-in name, a dict ours -> theirs, or None to pick the built-in map that matches
    the most of our required joints, then the most joints. Names compare without case and without a ``prefix:``.
    """
    index = {_norm_name(n): i for i, n in enumerate(bvh.names)}
    index.update({_norm_name(f"{bvh.names[j]}_end"): len(bvh.names) + k for k, j in enumerate(sorted(bvh.end_sites))})
    if joint_map is None:
        scores = {k: (sum(_norm_name(m[j]) in index for j in REQUIRED if m.get(j)),
                      sum(_norm_name(v) in index for v in m.values() if v)) for k, m in JOINT_MAPS.items()}
        name = max(scores, key=scores.get)
    elif isinstance(joint_map, str):
        if joint_map not in JOINT_MAPS:
            raise RetargetError(f"unknown joint map {joint_map!r}; built-in maps are {', '.join(JOINT_MAPS)}")
        name = joint_map
    elif isinstance(joint_map, dict):
        name = "custom"
    else:
        raise RetargetError(f"joint_map must be a map name, a dict or None, got {type(joint_map).__name__}")
    m = JOINT_MAPS[name] if name != "custom" else joint_map
    unknown = sorted(set(m) - set(JOINT_NAMES))
    if unknown:
        raise RetargetError(f"the joint map names joints our body does not have: {unknown}; ours are "
                            f"{', '.join(JOINT_NAMES)}")
    out, missing = {}, []
    for j, ours in enumerate(JOINT_NAMES):
        theirs = m.get(ours)
        if theirs is not None and _norm_name(theirs) not in index:
            if ours in REQUIRED:
                missing.append(f"{ours} <- {theirs}")
            theirs = None
        elif theirs is None and ours in REQUIRED:
            missing.append(f"{ours} <- (not mapped)")
        out[j] = None if theirs is None else index[_norm_name(theirs)]
    if missing:
        raise RetargetError(f"{bvh.path}: the {name} joint map cannot place joints our body needs: "
                            f"{'; '.join(missing)}. The file's joints are: {', '.join(bvh.names)} (and an End Site "
                            f"NAME_end after each of {', '.join(bvh.names[j] for j in sorted(bvh.end_sites)) or 'none'}). "
                            f"Pass joint_map={{our_joint: file_joint, ...}} (ours: {', '.join(JOINT_NAMES)})")
    return name, out


def describe_map(bvh: BVH, joint_map=None) -> tuple[str, list]:
    """``(map name, [(our joint, their joint or End Site name, or None)])``: what :func:`import_bvh` will use."""
    name, m = resolve_map(bvh, joint_map)
    ends = sorted(bvh.end_sites)
    label = lambda i: bvh.names[i] if i < len(bvh.names) else f"{bvh.names[ends[i - len(bvh.names)]]}_end"
    return name, [(ours, None if m[j] is None else label(m[j])) for j, ours in enumerate(JOINT_NAMES)]


# ---------------------------------------------------------------------------------------------
# small geometry helpers (numpy, float64, batched over frames)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True).clip(1e-12)


def _min_rotation(a, b):
    """The smallest rotation taking unit vectors ``a`` onto ``b``, ``(..., 3) -> (..., 3, 3)``."""
    a, b = np.broadcast_arrays(_unit(a), _unit(b))
    v, c = np.cross(a, b), (a * b).sum(-1)
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    R = np.eye(3) + K + (K @ K) / (1 + c)[..., None, None].clip(1e-9)
    # opposite vectors: a half turn about any axis perpendicular to a
    opp = c < -1 + 1e-9
    if opp.any():
        perp = _unit(np.cross(a[opp], np.where(np.abs(a[opp, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])))
        R[opp] = 2 * perp[:, :, None] * perp[:, None, :] - np.eye(3)
    return R


def _kabsch(u, v):
    """Rotations R ``(F, 3, 3)`` that best map the rest vectors ``u (n, 3)`` onto ``v (F, n, 3)``."""
    H = np.einsum("ni,fnj->fij", u, v)               # sum of u v^T
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.broadcast_to(np.eye(3), H.shape).copy()
    D[:, 2, 2] = d
    return np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)


def _with_end_sites(bvh: BVH, P, G):
    """Append each End Site as a joint (its parent's rotation, placed by its offset): ``(P, G, parents)``
    for ``P (F, J, 3)``, ``G (F, J, 3, 3)``."""
    ends = sorted(bvh.end_sites)
    if not ends:
        return P, G, list(bvh.parents)
    off = np.stack([bvh.end_sites[j] for j in ends])
    P_end = P[:, ends] + np.einsum("fkab,kb->fka", G[:, ends], off)
    return np.concatenate([P, P_end], 1), np.concatenate([G, G[:, ends]], 1), list(bvh.parents) + ends


def resample(R, t, fps_in: float, fps_out: float = FPS):
    """Local rotations ``(F, J, 3, 3)`` (slerp) and translations ``(F, J, 3)`` (linear) at ``fps_out``."""
    F = len(R)
    n_out = int(np.floor((F - 1) * fps_out / fps_in + 1e-4)) + 1
    if abs(fps_in - fps_out) < 1e-6 * fps_out or F == 1:        # a frame time written to 8 digits
        return R[:n_out], t[:n_out]
    s = np.arange(n_out) * (fps_in / fps_out)          # source frame of each output frame
    s = np.where(np.abs(s - np.round(s)) < 1e-6, np.round(s), s).clip(0, F - 1)
    i0 = np.floor(s).astype(int).clip(0, F - 1)
    i1 = (i0 + 1).clip(max=F - 1)
    w = (s - i0)[:, None]
    t_out = t[i0] * (1 - w)[..., None] + t[i1] * w[..., None]
    R_out = np.empty((n_out,) + R.shape[1:])
    for j in range(R.shape[1]):
        R_out[:, j] = Slerp(np.arange(F), Rotation.from_matrix(R[:, j]))(s).as_matrix()
    return R_out, t_out


# ---------------------------------------------------------------------------------------------
# import


# our axes from a file's: y up (BVH's usual) -> file +z becomes our +x (forward), +x our +y, +y our +z
UP_AXES = {"y": np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]]), "z": np.eye(3)}


@dataclass
class ImportedMotion:
    """A BVH take on our body: ``root (T, 3)``, ``rot6d (T, 22, 6)``, ``joints (T, 22, 3)`` float32, 30 fps,
    metres, z up; ``source (T, 22, 3)``: the file's matched joints, scaled to our body and placed like
    ours (NaN where our joint has no match); ``info``: what was read and decided."""

    root: torch.Tensor
    rot6d: torch.Tensor
    joints: torch.Tensor
    source: torch.Tensor
    info: dict = field(default_factory=dict)

    @property
    def frames(self) -> int:
        return len(self.root)


LEGS = (("pelvis", "left_hip", "left_knee", "left_ankle"), ("pelvis", "right_hip", "right_knee", "right_ankle"))


def _leg_length(P, mapped=None):
    """Mean length of the two legs (pelvis -> hip -> knee -> ankle) of a rest pose ``P``; ``mapped``: our
    joint -> row of P (None: P is ours)."""
    def length(chain):
        idx = [mapped[JOINT_INDEX[n]] if mapped is not None else JOINT_INDEX[n] for n in chain]
        return float(sum(np.linalg.norm(P[b] - P[a]) for a, b in zip(idx[:-1], idx[1:])))
    return 0.5 * (length(LEGS[0]) + length(LEGS[1]))


def _detect_up(rest, m) -> str:
    spine = rest[m[JOINT_INDEX["head"]]] - rest[m[JOINT_INDEX["pelvis"]]]   # End Sites included
    axis = int(np.argmax(np.abs(spine)))
    if axis == 0 or spine[axis] < 0:
        raise RetargetError(f"cannot tell the file's up axis: in its rest pose the head is at "
                            f"{np.round(spine, 3).tolist()} from the pelvis; pass up='y' or up='z'")
    return "yz"[axis - 1]


def import_bvh(path: str | os.PathLike, joint_map=None, up: str = "auto", floor: str = "feet",
               fps: int = FPS) -> ImportedMotion:
    """Read a BVH take onto our body (see the module docstring for how). ``joint_map``: a name of
    :data:`JOINT_MAPS`, a dict ours -> theirs, or None (the built-in map that fits the file)."""
    if up not in ("auto", "y", "z"):
        raise ValueError(f"up must be 'auto', 'y' or 'z', got {up!r}")
    if floor not in ("feet", "keep"):
        raise ValueError(f"floor must be 'feet' (put the feet on z = 0) or 'keep', got {floor!r}")
    bvh = path if isinstance(path, BVH) else read_bvh(path)
    map_name, m = resolve_map(bvh, joint_map)
    rest_file = bvh.rest_positions()[None]            # every channel at zero: identity rotations
    rest = _with_end_sites(bvh, rest_file, np.broadcast_to(np.eye(3), rest_file.shape + (3,)))[0][0]
    up = _detect_up(rest, m) if up == "auto" else up
    A = UP_AXES[up]
    R_loc, t_loc = bvh.local_transforms()
    R_loc, t_loc = resample(R_loc, t_loc, bvh.fps, fps)
    P, G, parents = _with_end_sites(bvh, *bvh_forward_kinematics(bvh.parents, R_loc, t_loc))
    P, G = P @ A.T, A @ G @ A.T                      # into our axes
    rest = rest @ A.T
    ours_rest = rest_joints().double().numpy()
    scale = _leg_length(ours_rest) / max(_leg_length(rest, m), 1e-12)
    P, rest = P * scale, rest * scale
    T = len(P)

    src = lambda j: P[:, m[j]]                       # (T, 3) of our joint j's match
    anchor = {}                                      # our joint -> the source joint standing for it
    for j in range(NUM_JOINTS):
        anchor[j] = m[j] if m[j] is not None else anchor.get(PARENTS[j])
    bone = lambda c: ours_rest[c] - ours_rest[PARENTS[c]]
    eps = 1e-4 * _leg_length(ours_rest)
    G_ours, C = np.empty((T, NUM_JOINTS, 3, 3)), {}
    for j in range(NUM_JOINTS):
        p = PARENTS[j]
        kids = [c for c in range(NUM_JOINTS) if PARENTS[c] == j and m[c] is not None and anchor[j] is not None
                and np.linalg.norm(rest[m[c]] - rest[anchor[j]]) > eps]
        if len(kids) >= 2:
            u = np.stack([_unit(bone(c)) for c in kids])
            v = np.stack([_unit(src(c) - P[:, anchor[j]]) for c in kids], axis=1)
            v_rest = np.stack([_unit(rest[m[c]] - rest[anchor[j]]) for c in kids])[None]
            G_ours[:, j], C[j] = _kabsch(u, v), _kabsch(u, v_rest)[0]
        elif len(kids) == 1:
            c = kids[0]
            u = _unit(bone(c))
            C[j] = _min_rotation(u, _unit(rest[m[c]] - rest[anchor[j]]))
            ref = G[:, parents[m[c]]] @ C[j]          # the source rotation that carries this bone
            d = _unit(src(c) - P[:, anchor[j]])
            G_ours[:, j] = _min_rotation(ref @ u, d) @ ref
        else:
            C[j] = C[p] if p >= 0 else np.eye(3)
            if m[j] is not None:
                G_ours[:, j] = G[:, m[j]] @ C[j]
            else:
                G_ours[:, j] = G_ours[:, p] if p >= 0 else np.eye(3)
    local = G_ours.copy()
    for j in range(1, NUM_JOINTS):
        local[:, j] = np.swapaxes(G_ours[:, PARENTS[j]], -1, -2) @ G_ours[:, j]
    root = src(0).copy()
    rot = torch.from_numpy(local)
    joints = forward_kinematics(rot, torch.from_numpy(root), REST_OFFSETS.double())[0].numpy()
    source = np.full((T, NUM_JOINTS, 3), np.nan)
    for j in range(NUM_JOINTS):
        if m[j] is not None:
            source[:, j] = src(j)
    lift = 0.0
    if floor == "feet":
        clear = np.stack([joints[:, JOINT_INDEX[n], 2] - h for n, h in FOOT_REST_HEIGHT.items()], -1).min(-1)
        lift = -float(np.percentile(clear, 10))
    root[:, 2] += lift
    joints[..., 2] += lift
    source[..., 2] += lift
    info = dict(file=str(bvh.path), joint_map=map_name, up=up, source_frames=bvh.frames,
                source_fps=round(bvh.fps, 4), frames=T, fps=fps, seconds=round((T - 1) / fps, 4),
                scale_m_per_unit=scale, lift_m=lift, unmatched=[JOINT_NAMES[j] for j in range(NUM_JOINTS) if m[j] is None])
    f32 = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32)
    return ImportedMotion(f32(root), f32(matrix_to_rot6d(rot)), f32(joints), f32(source), info)


def retarget_error(motion: ImportedMotion) -> dict:
    """How far our joints are from the scaled source's: ``retarget_err_cm`` (mean over frames and matched
    joints; it comes from the two skeletons' proportions, since bone lengths change), ``per_joint_cm``,
    ``bone_dir_err_deg``: the mean angle between our bones and the source's (what retargeting keeps), and
    ``proportions_err_cm``: what the proportions alone cost, our segments laid exactly along the source's
    (:func:`_proportions_only`): the part of ``retarget_err_cm`` that no choice of rotations removes."""
    ok = ~torch.isnan(motion.source[0, :, 0])
    d = (motion.joints - motion.source).norm(dim=-1)[:, ok]          # (T, matched)
    names = [n for n, k in zip(JOINT_NAMES, ok.tolist()) if k]
    # bones whose two ends are both matched: the angle between our bone and the source's
    bones = [(PARENTS[c], c) for c in range(1, NUM_JOINTS) if ok[c] and ok[PARENTS[c]]]
    ours = torch.stack([motion.joints[:, c] - motion.joints[:, p] for p, c in bones], 1)
    theirs = torch.stack([motion.source[:, c] - motion.source[:, p] for p, c in bones], 1)
    cos = torch.nn.functional.cosine_similarity(ours.double(), theirs.double(), dim=-1).clamp(-1, 1)
    return dict(retarget_err_cm=100 * float(d.mean()), bone_dir_err_deg=float(torch.rad2deg(torch.acos(cos)).mean()),
                proportions_err_cm=100 * float(_proportions_only(motion.source.double(), ok).mean()),
                per_joint_cm={n: round(100 * float(v), 2) for n, v in zip(names, d.mean(0))})


def _proportions_only(source: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    """``(T, matched)`` distances from the source's joints of a chain with our segment lengths whose every
    segment points exactly along the source's, from the source's pelvis: the error that the proportions
    alone make when bone directions are kept. A segment runs from a matched joint to its nearest matched
    ancestor (spine3 -> shoulder where the file has no collar), its length our rest pose's. Not a bound a
    rigid body reaches: our pelvis cannot point its three bones along three source bones that meet at
    other angles (docs/results/notes.md)."""
    ours = rest_joints().double()
    pos = torch.full_like(source, float("nan"))
    pos[:, 0] = source[:, 0]
    for c in range(1, NUM_JOINTS):            # parents come before children
        if not ok[c]:
            continue
        a = PARENTS[c]
        while not ok[a]:
            a = PARENTS[a]
        u = torch.nn.functional.normalize(source[:, c] - source[:, a], dim=-1)
        pos[:, c] = pos[:, a] + (ours[c] - ours[a]).norm() * u
    return (pos - source).norm(dim=-1)[:, ok]


# ---------------------------------------------------------------------------------------------
# export


def to_bvh(root, rot6d, fps: int = FPS, order: str = "ZYX", names: dict | None = None) -> BVH:
    """Our motion ``root (T, 3)``, ``rot6d (T, 22, 6)`` as a :class:`BVH` (y up, metres, ``order`` channels)."""
    if order not in ORDERS:
        raise ValueError(f"order must be one of {', '.join(ORDERS)}, got {order!r}")
    if not (isinstance(fps, (int, float)) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    root, rot6d = check_motion(root, rot6d, "the motion to export")
    names = names or EXPORT_NAMES
    A = UP_AXES["y"]
    R = rot6d_to_matrix(rot6d.double()).numpy()
    R = A.T @ R @ A                                   # into the file's axes
    pos = root.double().numpy() @ A                   # = (A^T p) per frame
    cols = []
    for j in range(NUM_JOINTS):
        e = matrix_to_euler(R[:, j], order)
        e = np.rad2deg(np.unwrap(np.deg2rad(e), axis=0))     # no 360-degree flips between frames
        cols.append(np.concatenate([pos, e], -1) if j == 0 else e)
    chans = [tuple(f"{a}rotation" for a in order)] * NUM_JOINTS
    chans[0] = ("Xposition", "Yposition", "Zposition") + chans[0]
    offsets = REST_OFFSETS.double().numpy() @ A
    ends = {}
    for j in range(NUM_JOINTS):                       # an End Site on every leaf, 0.05 m along its bone
        if j not in PARENTS:
            d = _unit(offsets[j]) if np.linalg.norm(offsets[j]) > 0 else np.array([0, 1.0, 0])
            ends[j] = 0.05 * d
    return BVH([names[n] for n in JOINT_NAMES], list(PARENTS), offsets, chans, 1.0 / fps,
               np.concatenate(cols, -1), ends)


def export_bvh(path: str | os.PathLike, root, rot6d, fps: int = FPS, order: str = "ZYX") -> Path:
    """Write our motion as a BVH file (see :func:`to_bvh`); returns the path."""
    b = to_bvh(root, rot6d, fps, order)
    b.path = str(path)
    return write_bvh(path, b)


__all__ = ["BVHError", "FPS", "ImportedMotion", "JOINT_MAPS", "RetargetError", "describe_map", "export_bvh", "import_bvh",
           "resolve_map", "retarget_error", "to_bvh"]
