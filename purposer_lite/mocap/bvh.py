"""The BVH file format: read a file into a skeleton and its channel values, forward kinematics in the
file's own units and axes, and write one.

Why our own reader (about 200 lines) rather than a package from the registry: the two maintained ones
we looked at do not fit. ``bvh`` (PyPI 0.3) tokenises the file and answers channel queries, but keeps no
line numbers (a malformed file fails with an IndexError or ValueError that does not say where), does no
forward kinematics and accepts NaN values silently; ``bvhio`` does kinematics, but through its own
math package (PyGLM) and scene-graph types, and reports errors without the line either. What we need
is small: the hierarchy, one row of floats per frame, and errors that name the file, the line and what
was wrong. Format reference: the Biovision BVH description as documented by Meredith & Maddock,
"Motion Capture File Formats Explained" (2001), and Blender's importer, which we follow on:
- channels are listed left to right and the rotation is their product in that order, applied to column
  vectors: ``CHANNELS 3 Zrotation Yrotation Xrotation`` means ``R = Rz(a) @ Ry(b) @ Rx(c)``, in degrees;
- a joint's position channels, when present, replace its OFFSET (LAFAN1 has them on every joint);
- the rest pose is every channel at zero: each joint's frame is then parallel to the file's axes.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from data_synth.files import atomic_write

AXES = "XYZ"
ROTATION_CHANNELS = tuple(f"{a}rotation" for a in AXES)
POSITION_CHANNELS = tuple(f"{a}position" for a in AXES)
ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")      # every Tait-Bryan order a file may declare


class BVHError(ValueError):
    """A BVH file that cannot be read; the message names the file, the line and what was wrong."""

    def __init__(self, path, line: int | None, what: str):
        where = f"{path}, line {line}" if line is not None else f"{path}"
        super().__init__(f"{where}: {what}")
        self.path, self.line, self.what = path, line, what


@dataclass
class BVH:
    """A skeleton and its motion as the file gives them.

    ``names[j]``, ``parents[j]`` (-1 for the root; parents come before children), ``offsets[j]`` (the
    joint's place in its parent's frame, file units), ``channels[j]`` (the channel names of joint j, in
    file order), ``end_sites`` (joint index -> the offset of its End Site), ``frame_time`` (seconds) and
    ``values`` ``(frames, channels)`` in file order, angles in degrees.
    """

    names: list
    parents: list
    offsets: np.ndarray
    channels: list
    frame_time: float
    values: np.ndarray
    end_sites: dict = field(default_factory=dict)
    path: str = "<memory>"

    @property
    def frames(self) -> int:
        return len(self.values)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def columns(self, j: int) -> list:
        """Column indices of joint j's channels in ``values``."""
        start = sum(len(c) for c in self.channels[:j])
        return list(range(start, start + len(self.channels[j])))

    def local_transforms(self):
        """Per joint local rotations ``(F, J, 3, 3)`` and translations ``(F, J, 3)`` (file units)."""
        F, J = self.frames, len(self.names)
        R = np.broadcast_to(np.eye(3), (F, J, 3, 3)).copy()
        t = np.broadcast_to(self.offsets, (F, J, 3)).copy()
        for j in range(J):
            cols, chans = self.columns(j), self.channels[j]
            rot = [(c, k) for c, k in zip(chans, cols) if c in ROTATION_CHANNELS]
            pos = [(c, k) for c, k in zip(chans, cols) if c in POSITION_CHANNELS]
            if rot:
                order = "".join(c[0] for c, _ in rot)
                R[:, j] = euler_to_matrix(self.values[:, [k for _, k in rot]], order)
            if pos:                                   # position channels replace the offset
                for c, k in pos:
                    t[:, j, AXES.index(c[0])] = self.values[:, k]
        return R, t

    def forward_kinematics(self):
        """World positions ``(F, J, 3)`` and global rotations ``(F, J, 3, 3)``, in the file's units and axes."""
        return forward_kinematics(self.parents, *self.local_transforms())

    def rest_positions(self) -> np.ndarray:
        """Joint positions ``(J, 3)`` with every channel at zero (the file's rest pose)."""
        P = np.zeros((len(self.names), 3))
        for j, p in enumerate(self.parents):
            P[j] = self.offsets[j] if p < 0 else P[p] + self.offsets[j]
        return P


def forward_kinematics(parents, R: np.ndarray, t: np.ndarray):
    """Chain local rotations ``R (F, J, 3, 3)`` and translations ``t (F, J, 3)`` down a hierarchy whose
    parents come before their children: world positions ``(F, J, 3)`` and global rotations ``(F, J, 3, 3)``."""
    G, P = np.empty_like(R), np.empty_like(t)
    for j, p in enumerate(parents):
        if p < 0:
            G[:, j], P[:, j] = R[:, j], t[:, j]
        else:
            G[:, j] = G[:, p] @ R[:, j]
            P[:, j] = P[:, p] + np.einsum("fab,fb->fa", G[:, p], t[:, j])
    return P, G


# ---------------------------------------------------------------------------------------------
# Euler angles


def _axis_rotation(angle: np.ndarray, axis: int) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    i, k = (axis + 1) % 3, (axis + 2) % 3
    R[..., axis, axis] = 1
    R[..., i, i], R[..., k, k] = c, c
    R[..., i, k], R[..., k, i] = -s, s
    return R


def euler_to_matrix(degrees: np.ndarray, order: str) -> np.ndarray:
    """``(..., 3)`` angles in degrees, applied as ``R = R_order[0] @ R_order[1] @ R_order[2]``."""
    rad = np.deg2rad(np.asarray(degrees, float))
    R = _axis_rotation(rad[..., 0], AXES.index(order[0]))
    for n in range(1, len(order)):
        R = R @ _axis_rotation(rad[..., n], AXES.index(order[n]))
    return R


def matrix_to_euler(R: np.ndarray, order: str) -> np.ndarray:
    """Inverse of :func:`euler_to_matrix` for a Tait-Bryan ``order`` (three different axes): ``(..., 3)``
    degrees, the middle angle in [-90, 90]. The last angle is solved from what the first two leave, so
    ``euler_to_matrix(matrix_to_euler(R))`` gives R back even at gimbal lock."""
    if order not in ORDERS:
        raise ValueError(f"rotation order must be one of {', '.join(ORDERS)}, got {order!r}")
    i, j, k = (AXES.index(a) for a in order)
    s = 1.0 if (j - i) % 3 == 1 else -1.0             # +1 for the cyclic orders XYZ, YZX, ZXY
    b = np.arcsin(np.clip(s * R[..., i, k], -1.0, 1.0))
    a = np.arctan2(-s * R[..., j, k], R[..., k, k])
    near_lock = np.abs(np.cos(b)) < 1e-6
    a = np.where(near_lock, 0.0, a)                   # at the lock only a + c (or a - c) is defined
    rest = np.swapaxes(_axis_rotation(b, j), -1, -2) @ np.swapaxes(_axis_rotation(a, i), -1, -2) @ R
    k1, k2 = (k + 1) % 3, (k + 2) % 3
    c = np.arctan2(rest[..., k2, k1], rest[..., k1, k1])
    return np.rad2deg(np.stack([a, b, c], axis=-1))


# ---------------------------------------------------------------------------------------------
# reading


def _number(tok: str, path, line: int, what: str) -> float:
    try:
        v = float(tok)
    except ValueError:
        raise BVHError(path, line, f"{what}: {tok!r} is not a number") from None
    if not math.isfinite(v):
        raise BVHError(path, line, f"{what} is {tok} (not a finite number)")
    return v


def read_bvh(path: str | os.PathLike) -> BVH:
    """Parse a BVH file. Any channel order; position channels on any joint; End Sites kept.

    Raises :class:`BVHError` naming the file and the line for: a missing or unreadable file, a broken
    hierarchy (unknown keyword, unbalanced braces, a bad CHANNELS line), a frame count or frame time
    that is not a positive number, a frame with the wrong number of values, a value that is not a
    finite number, and fewer frames than the header declares (a truncated file).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise BVHError(path, None, f"cannot be read ({e.strerror or e})") from None
    lines = text.splitlines()
    pos = 0                                                 # index of the next line to read

    def next_tokens():
        nonlocal pos
        while pos < len(lines):
            pos += 1
            toks = lines[pos - 1].split()
            if toks:
                return toks, pos
        raise BVHError(path, pos, "the file ends inside the HIERARCHY section (truncated?)")

    toks, ln = next_tokens()
    if toks != ["HIERARCHY"]:
        raise BVHError(path, ln, f"a BVH file starts with HIERARCHY, found {' '.join(toks)[:40]!r}")
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    stack = []                       # open blocks: joint index, or None for an End Site
    pending = None                   # (kind, name) waiting for its '{'
    while True:
        toks, ln = next_tokens()
        key = toks[0]
        if key in ("ROOT", "JOINT"):
            if (key == "ROOT") != (not stack):
                raise BVHError(path, ln, "ROOT must come first and only once; JOINT only inside a joint")
            if stack and stack[-1] is None:
                raise BVHError(path, ln, "a JOINT inside an End Site")
            if len(toks) < 2:
                raise BVHError(path, ln, f"{key} without a name")
            pending = (key, " ".join(toks[1:]))
        elif key == "End":
            if not stack or stack[-1] is None:
                raise BVHError(path, ln, "an End Site outside a joint")
            pending = ("End", None)
        elif key == "{":
            if pending is None:
                raise BVHError(path, ln, "'{' without a ROOT, JOINT or End Site before it")
            if pending[0] == "End":
                stack.append(None)
            else:
                if pending[1] in names:
                    raise BVHError(path, ln, f"joint name {pending[1]!r} used twice")
                names.append(pending[1])
                parents.append(stack[-1] if stack else -1)
                offsets.append(None)
                channels.append(None)
                stack.append(len(names) - 1)
            pending = None
        elif key == "}":
            if not stack:
                raise BVHError(path, ln, "'}' without a block to close")
            j = stack.pop()
            if j is not None and offsets[j] is None:
                raise BVHError(path, ln, f"joint {names[j]!r} has no OFFSET")
            if j is not None and channels[j] is None:
                raise BVHError(path, ln, f"joint {names[j]!r} has no CHANNELS")
            if not stack:
                break
        elif key == "OFFSET":
            if not stack:
                raise BVHError(path, ln, "OFFSET outside a joint")
            if len(toks) != 4:
                raise BVHError(path, ln, f"OFFSET needs 3 numbers, found {len(toks) - 1}")
            off = np.array([_number(t, path, ln, "OFFSET value") for t in toks[1:]])
            if stack[-1] is None:
                end_sites[stack[-2]] = off
            else:
                offsets[stack[-1]] = off
        elif key == "CHANNELS":
            if not stack or stack[-1] is None:
                raise BVHError(path, ln, "CHANNELS outside a joint")
            try:
                n = int(toks[1])
            except (IndexError, ValueError):
                raise BVHError(path, ln, "CHANNELS needs a count, then that many channel names") from None
            chans = toks[2:]
            if n != len(chans):
                raise BVHError(path, ln, f"CHANNELS declares {n} channels but names {len(chans)}")
            bad = [c for c in chans if c not in ROTATION_CHANNELS + POSITION_CHANNELS]
            if bad:
                raise BVHError(path, ln, f"unknown channel {bad[0]!r}; channels are "
                                         f"{', '.join(POSITION_CHANNELS + ROTATION_CHANNELS)}")
            rot = [c for c in chans if c in ROTATION_CHANNELS]
            if len(set(chans)) != len(chans) or len(rot) not in (0, 3):
                raise BVHError(path, ln, f"joint {names[stack[-1]]!r} needs three different rotation channels "
                                         f"(or none), found {' '.join(chans)}")
            channels[stack[-1]] = tuple(chans)
        else:
            raise BVHError(path, ln, f"unexpected {key!r} in the hierarchy")
    n_chan = sum(len(c) for c in channels)

    toks, ln = next_tokens()
    if toks != ["MOTION"]:
        raise BVHError(path, ln, f"MOTION expected after the hierarchy, found {' '.join(toks)[:40]!r}")
    toks, ln = next_tokens()
    if len(toks) != 2 or toks[0] != "Frames:":
        raise BVHError(path, ln, "a 'Frames: N' line expected")
    try:
        n_frames = int(toks[1])
    except ValueError:
        raise BVHError(path, ln, f"the frame count {toks[1]!r} is not an integer") from None
    if n_frames < 1:
        raise BVHError(path, ln, f"the file declares {n_frames} frames; at least one is needed")
    toks, ln = next_tokens()
    if len(toks) != 3 or toks[:2] != ["Frame", "Time:"]:
        raise BVHError(path, ln, "a 'Frame Time: SECONDS' line expected")
    frame_time = _number(toks[2], path, ln, "the frame time")
    if frame_time <= 0:
        raise BVHError(path, ln, f"the frame time must be positive, found {toks[2]}")

    rows = []
    for i in range(pos, len(lines)):
        toks = lines[i].split()
        if not toks:
            continue
        if len(rows) == n_frames:
            raise BVHError(path, i + 1, f"more frames than the {n_frames} the header declares")
        if len(toks) != n_chan:
            last = not any(line.strip() for line in lines[i + 1:])
            raise BVHError(path, i + 1, f"frame {len(rows)} has {len(toks)} values; the hierarchy declares "
                                        f"{n_chan} channels" + ("; the file ends inside this frame (truncated?)"
                                                                if last and len(toks) < n_chan else ""))
        try:
            row = np.array(toks, dtype=float)
        except ValueError:
            bad = next(t for t in toks if not _is_float(t))
            raise BVHError(path, i + 1, f"frame {len(rows)}: {bad!r} is not a number") from None
        if not np.isfinite(row).all():
            c = int(np.flatnonzero(~np.isfinite(row))[0])
            raise BVHError(path, i + 1, f"frame {len(rows)}, value {c} ({_channel_name(names, channels, c)}) "
                                        f"is {toks[c]} (not a finite number)")
        rows.append(row)
    if len(rows) < n_frames:
        raise BVHError(path, len(lines), f"the header declares {n_frames} frames, the file has {len(rows)} "
                                         f"(truncated?)")
    return BVH(names, parents, np.array(offsets, float), channels, frame_time,
               np.array(rows).reshape(n_frames, n_chan), end_sites, str(path))


def _is_float(tok: str) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False


def _channel_name(names, channels, c: int) -> str:
    for n, ch in zip(names, channels):
        if c < len(ch):
            return f"joint {n!r} {ch[c]}"
        c -= len(ch)
    return "?"


# ---------------------------------------------------------------------------------------------
# writing


def write_bvh(path: str | os.PathLike, bvh: BVH, precision: int = 6) -> Path:
    """Write ``bvh`` to ``path`` (atomically: a reader never sees half a file)."""
    out = ["HIERARCHY"]
    children = {j: [c for c, p in enumerate(bvh.parents) if p == j] for j in range(len(bvh.names))}
    fmt = lambda v: f"{v:.{precision}f}"

    def joint(j, depth):
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if bvh.parents[j] < 0 else 'JOINT'} {bvh.names[j]}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {' '.join(fmt(v) for v in bvh.offsets[j])}")
        out.append(f"{pad}\tCHANNELS {len(bvh.channels[j])} {' '.join(bvh.channels[j])}")
        for c in children[j]:
            joint(c, depth + 1)
        if j in bvh.end_sites:
            out.extend([f"{pad}\tEnd Site", f"{pad}\t{{",
                        f"{pad}\t\tOFFSET {' '.join(fmt(v) for v in bvh.end_sites[j])}", f"{pad}\t}}"])
        out.append(f"{pad}}}")

    order = []                                   # joints in the order the file lists them (depth first)
    stack = [bvh.parents.index(-1)]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    joint(order[0], 0)
    cols = [k for j in order for k in bvh.columns(j)]    # a reader takes the values in that order
    out += ["MOTION", f"Frames: {bvh.frames}", f"Frame Time: {bvh.frame_time:.10g}"]
    out += [" ".join(fmt(v) for v in row) for row in bvh.values[:, cols]]
    text = "\n".join(out) + "\n"
    return atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))
