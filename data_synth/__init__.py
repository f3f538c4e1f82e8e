"""data_synth: procedural rooms and human motions, our stand-in for ScanNet + HUMANISE.

Where each piece lives (paper Sec. 3.4 / 4.1 describe the real data it replaces):

- ``skeleton.py``      22-joint SMPL-order body, parents from named chains, forward kinematics
- ``rotations.py``     axis-angle, matrices, 6D
- ``body_surface.py``  capsules per bone, surface points and the named marker set
- ``furniture.py``     the catalogue (chair, couch, bed, table, desk, cabinet) and interaction surfaces
- ``scene.py``         seeded rooms, furniture placement, meshes, point clouds
- ``sdf.py``           exact signed distance to furniture (negative inside)
- ``navigation.py``    bird's-eye occupancy with clearance, A* paths
- ``locomotion.py``    footsteps, planted feet, pelvis trajectory
- ``posing.py``        leg IK and pose assembly
- ``phases.py``        walking, lowering, lying, holding as pose targets
- ``actions.py``       walk / sit / stand_up / lie / idle clips with ground truth
- ``dataset.py``       build, split by scene, canonicalise, cache, load
- ``stats.py``         ground-truth statistics
- ``viewer.py``        3D (pythreejs) and top-view (matplotlib) displays

Conventions: metres, seconds, 30 fps, z up, floor at z = 0; tensors batch-first:
motion ``(B, T, ...)``, joints ``(B, T, J, 3)``, scene points ``(B, N, 3)``.
"""
from .actions import ACTIONS, ActionError, Clip, generate_clip
from .dataset import DatasetConfig, DatasetError, PRESETS, SyntheticDataset, build, load, load_or_build
from .furniture import LABELS
from .navigation import OccupancyGrid, PathError
from .scene import RoomTooSmallError, Scene, SceneConfig, generate_scene
from .skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS, forward_kinematics

__all__ = [
    "ACTIONS", "ActionError", "Clip", "generate_clip", "DatasetConfig", "DatasetError", "PRESETS",
    "SyntheticDataset", "build", "load", "load_or_build", "LABELS", "OccupancyGrid", "PathError",
    "RoomTooSmallError", "Scene", "SceneConfig", "generate_scene", "JOINT_NAMES", "NUM_JOINTS",
    "PARENTS", "forward_kinematics",
]
