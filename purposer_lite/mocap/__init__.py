"""Real motion in and out: BVH motion capture read onto our 22-joint body, any motion of ours written as
BVH, and imported takes as a dataset.

- :mod:`.bvh`: the file format (reader with errors naming the file and line, forward kinematics, writer);
- :mod:`.retarget`: joint-name maps, :func:`import_bvh` (retargeting, 30 fps, metres, z up) and
  :func:`export_bvh`;
- :mod:`.dataset`: windows of imported takes in the dataset folder format (``python -m purposer_lite.mocap
  import FILE_OR_DIR... --out DIR``);
- :mod:`.takes`: the CMU take beside the project, or a take the project writes itself.
"""
from .bvh import BVH, BVHError, read_bvh, write_bvh
from .retarget import (FPS, JOINT_MAPS, ImportedMotion, RetargetError, describe_map, export_bvh, import_bvh,
                       resolve_map, retarget_error, to_bvh)
from .takes import shared_take, synthetic_take

__all__ = ["BVH", "BVHError", "FPS", "ImportedMotion", "JOINT_MAPS", "RetargetError", "describe_map", "export_bvh",
           "import_bvh", "read_bvh", "resolve_map", "retarget_error", "shared_take", "synthetic_take", "to_bvh",
           "write_bvh"]
