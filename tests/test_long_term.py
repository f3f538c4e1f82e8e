import subprocess
import sys

import numpy as np
import pytest
import torch

from data_synth.rotations import rot6d_to_matrix
from purposer_lite.long_term import CommandError, check_names, parse_commands, resolve
from purposer_lite.targets import (TargetConfig, TargetPoseVAE, condition_vector, from_object_frame, sample_targets,
                                   target_training_set, to_object_frame, train_targets)


def test_parse_and_check_commands(scene):
    assert parse_commands("sit:chair, lie:Bed") == [("sit", "chair"), ("lie", "bed")]
    for text, msg in [("sit", "not ACTION:OBJECT"), ("", "no commands"), ("dance:chair", "unknown action 'dance'"),
                      ("sit:sofa", "unknown object 'sofa'.*chair, couch, bed"), ("lie:chair", "cannot lie on a chair")]:
        with pytest.raises(CommandError, match=msg):
            check_names(parse_commands(text))
    missing = next(label for label in ("desk", "cabinet", "table", "couch", "bed") if not scene.objects_with(label))
    with pytest.raises(CommandError, match=f"has no {missing}; it has .*#"):
        resolve(scene, [("walk", missing)])


def test_object_frame_round_trip(debug_dataset):
    c = debug_dataset.clip("train", 0)
    origin, yaw = np.array([1.0, 2.0, 0.45]), 0.8
    v = to_object_frame(c["root"][-1], c["rot6d"][-1], origin, yaw)
    r, q = from_object_frame(v[None], origin, yaw)
    assert torch.allclose(r[0], c["root"][-1], atol=1e-5)
    assert torch.allclose(rot6d_to_matrix(q[0]), rot6d_to_matrix(c["rot6d"][-1]), atol=1e-5)


def test_target_poses_rest_on_their_object(debug_dataset):
    torch.manual_seed(0)
    x, c = target_training_set(debug_dataset)
    assert x.shape[1] == 135 and len(x) == len(c)
    model = TargetPoseVAE(TargetConfig(steps=150, width=64))
    train_targets(model, x, c, progress=False)
    from data_synth.stats import body_surface_from_motion
    for sid in debug_dataset.scene_ids("test"):
        scene = debug_dataset.scene(sid)
        for o in scene.objects:
            if "sit" not in o.affordances:
                continue
            r, q = sample_targets(model, scene, "sit", o.id, n=2, seed=0)
            assert r.shape == (2, 3) and q.shape == (2, 22, 6)
            pts = body_surface_from_motion(r[:, None], q[:, None])[:, 0]
            d = torch.stack([scene.sdf(p, [o.id]).min() for p in pts])
            assert torch.all(d.abs() < 0.02), d            # placed on the seat
    with pytest.raises(ValueError, match="cannot lie on a chair"):
        condition_vector("lie", next(o for o in scene.objects if o.label == "chair"))
    with pytest.raises(ValueError, match="no target poses for action 'walk'"):
        condition_vector("walk", scene.objects[0])
    with pytest.raises(ValueError, match="has no object #99"):
        sample_targets(model, scene, "sit", 99)


def test_demo_cli_rejects_bad_commands_quickly(tmp_path):
    for cmds, msg in [("dance:chair", "unknown action"), ("sit:sofa", "unknown object"), ("lie:table", "cannot lie")]:
        r = subprocess.run([sys.executable, "-m", "purposer_lite", "demo", "--out", str(tmp_path), "--commands", cmds],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode != 0 and msg in r.stderr and "Traceback" not in r.stderr
