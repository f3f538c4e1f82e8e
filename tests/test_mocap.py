"""BVH in and out (purposer_lite.mocap): the format, retargeting onto our body, resampling, bad files.

Every BVH here is written by the test itself (a user's clone has no ../shared/mocap)."""
import json

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from data_synth.dataset import load
from data_synth.skeleton import JOINT_INDEX, NUM_JOINTS
from purposer_lite.mocap import (BVHError, RetargetError, export_bvh, import_bvh, read_bvh, retarget_error, to_bvh,
                                 write_bvh)
from purposer_lite.mocap.bvh import ORDERS, euler_to_matrix, matrix_to_euler
from purposer_lite.mocap.dataset import MIRROR_JOINTS, WindowConfig, mirrored, take_splits, time_scaled, windows


@pytest.fixture(scope="module")
def clip(debug_dataset):
    """A dataset clip with some motion in it (the one whose pelvis travels farthest)."""
    d = debug_dataset.train
    far = (d["root"][:, -1, :2] - d["root"][:, 0, :2]).norm(dim=-1).argmax()
    return d["root"][far], d["rot6d"][far], d["joints"][far]


def tripled_take(path, clip):
    """``clip`` played three times over (192 frames: train and test windows), written as BVH to ``path``."""
    root, rot6d, _ = clip
    export_bvh(path, root.repeat(3, 1), rot6d.repeat(3, 1, 1))
    return path


def small_vq(seed=0, fit_on=None):
    """A small auto-encoder with weights drawn from ``seed``, its normaliser fitted on the split ``fit_on``."""
    from purposer_lite.autoencoder import MotionVQ, VQConfig

    torch.manual_seed(seed)
    vq = MotionVQ(VQConfig(width=16, blocks=1, groups=2, codes=8, code_dim=4))
    if fit_on is not None:
        vq.normalizer.fit(vq.raw_features(fit_on["root"], fit_on["rot6d"]))
    return vq


def three_joint_bvh(order="ZXY", angles=((30.0, 0.0, 0.0), (0.0, 90.0, 0.0)), fps=30, frames=2):
    """Root at (1, 2, 3) with a child 1 unit along +y and a grandchild 1 unit along +x."""
    ch = " ".join(f"{a}rotation" for a in order)
    rows = []
    for f in range(frames):
        a, b = angles
        rows.append(" ".join(map(str, [1, 2, 3, *a, *b, 0, 0, 0])))
    return (f"HIERARCHY\nROOT A\n{{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition {ch}\n"
            f"\tJOINT B\n\t{{\n\t\tOFFSET 0 1 0\n\t\tCHANNELS 3 {ch}\n"
            f"\t\tJOINT C\n\t\t{{\n\t\t\tOFFSET 1 0 0\n\t\t\tCHANNELS 3 {ch}\n"
            f"\t\t\tEnd Site\n\t\t\t{{\n\t\t\t\tOFFSET 0 0 1\n\t\t\t}}\n\t\t}}\n\t}}\n}}\n"
            f"MOTION\nFrames: {frames}\nFrame Time: {1 / fps}\n" + "\n".join(rows) + "\n")


# --- the format -------------------------------------------------------------------------------


@pytest.mark.parametrize("order", ORDERS)
def test_euler_angles_match_scipy_intrinsic_and_invert(order):
    R = Rotation.random(200, random_state=1).as_matrix()
    e = matrix_to_euler(R, order)
    np.testing.assert_allclose(euler_to_matrix(e, order), R, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_euler(order, e, degrees=True).as_matrix(), R, atol=1e-12)
    lock = euler_to_matrix(np.array([[20.0, 90.0, 35.0]]), order)         # gimbal lock: still exact
    np.testing.assert_allclose(euler_to_matrix(matrix_to_euler(lock, order), order), lock, atol=1e-9)


def test_three_joint_forward_kinematics_known_answer(tmp_path):
    p = tmp_path / "three.bvh"
    p.write_text(three_joint_bvh("ZXY", angles=((90.0, 0.0, 0.0), (0.0, 0.0, 90.0))))
    b = read_bvh(p)
    assert b.names == ["A", "B", "C"] and b.parents == [-1, 0, 1] and b.frames == 2
    assert b.fps == pytest.approx(30)
    P, G = b.forward_kinematics()
    # A turns 90 degrees about z: B (1 along +y) goes to -x; B turns 90 about y (in A's turned frame):
    # C's offset +x -> -z locally, then A's z-turn leaves z alone
    np.testing.assert_allclose(P[0], [[1, 2, 3], [0, 2, 3], [0, 2, 2]], atol=1e-12)
    np.testing.assert_allclose(G[0, 2], euler_to_matrix(np.array([90.0, 0, 0]), "ZXY")
                               @ euler_to_matrix(np.array([0, 0, 90.0]), "ZXY"), atol=1e-12)
    assert 2 in b.end_sites and np.allclose(b.end_sites[2], [0, 0, 1])


@pytest.mark.parametrize("order", ORDERS)
def test_every_channel_order_reads_back_the_same_motion(tmp_path, clip, order):
    root, rot6d, joints = clip
    export_bvh(tmp_path / "m.bvh", root, rot6d, order=order)
    text = (tmp_path / "m.bvh").read_text()
    assert f"CHANNELS 3 {' '.join(a + 'rotation' for a in order)}" in text
    back = import_bvh(tmp_path / "m.bvh", floor="keep")
    assert (back.joints - joints).norm(dim=-1).max() < 1e-4


def test_position_channels_on_every_joint_replace_the_offsets(tmp_path):
    text = three_joint_bvh().replace("CHANNELS 3 Z", "CHANNELS 6 Xposition Yposition Zposition Z")
    text = "\n".join(line if not line[:1].isdigit() else " ".join(line.split()[:6] + ["0", "5", "0"] +
                     line.split()[6:9] + ["7", "0", "0"] + line.split()[9:]) for line in text.splitlines())
    p = tmp_path / "pos.bvh"
    p.write_text(text)
    b = read_bvh(p)
    R, t = b.local_transforms()
    np.testing.assert_allclose(t[0, 1], [0, 5, 0])
    np.testing.assert_allclose(t[0, 2], [7, 0, 0])


# --- round trips ----------------------------------------------------------------------------------


def test_export_import_round_trip_every_joint_within_1e4_m(tmp_path, clip):
    root, rot6d, joints = clip
    path = export_bvh(tmp_path / "clip.bvh", root, rot6d)
    back = import_bvh(path, floor="keep")
    assert back.info["joint_map"] == "mixamo" and back.frames == len(root)
    assert back.info["scale_m_per_unit"] == pytest.approx(1.0, abs=1e-6)
    assert (back.joints - joints).norm(dim=-1).max() < 1e-4
    assert (back.root - root).norm(dim=-1).max() < 1e-4
    # the rotations come back too, end joints included (not only the positions)
    assert (back.rot6d - rot6d).abs().max() < 1e-4
    # a dataset clip stands on the floor: putting the feet on z = 0 changes it by under a centimetre
    assert (import_bvh(path).joints - joints).norm(dim=-1).max() < 0.01
    assert retarget_error(back)["retarget_err_cm"] < 1e-2


def test_proportions_err_is_what_a_longer_bone_costs(tmp_path, clip):
    """A file with our skeleton but a forearm 10 cm longer: retargeting keeps the forearm's direction with our
    length, so the source's wrist is 10 cm further on in every frame (1 of the 22 joints, all matched: 10 / 22 cm on the
    mean), and that is all the error there is."""
    root, rot6d, _ = clip
    b = to_bvh(root, rot6d)
    w = JOINT_INDEX["left_wrist"]
    b.offsets[w] = b.offsets[w] * (1 + 0.10 / np.linalg.norm(b.offsets[w]))
    back = import_bvh(write_bvh(tmp_path / "long_arm.bvh", b), floor="keep")
    err = retarget_error(back)
    assert err["proportions_err_cm"] == pytest.approx(10 / 22, abs=1e-3)
    assert err["retarget_err_cm"] == pytest.approx(err["proportions_err_cm"], abs=1e-3)
    assert err["per_joint_cm"]["left_wrist"] == pytest.approx(10.0, abs=0.01)
    assert retarget_error(import_bvh(export_bvh(tmp_path / "same.bvh", root, rot6d)))["proportions_err_cm"] < 1e-3


def test_export_is_blender_style_bvh(tmp_path, clip):
    root, rot6d, _ = clip
    text = export_bvh(tmp_path / "x.bvh", root, rot6d).read_text()
    lines = text.splitlines()
    assert lines[:2] == ["HIERARCHY", "ROOT Hips"]
    assert "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation" in text
    assert lines[lines.index("MOTION") + 2] == "Frame Time: 0.03333333333"
    assert text.count("JOINT ") == NUM_JOINTS - 1 and "LeftUpLeg" in text and "RightHand" in text
    b = read_bvh(tmp_path / "x.bvh")
    # y up: the rest pose's head is above the hips along +y
    rest = b.rest_positions()
    assert rest[b.names.index("Head"), 1] > 0.4


def test_units_and_up_axis_do_not_change_the_motion(tmp_path, clip):
    root, rot6d, joints = clip
    cm = to_bvh(root, rot6d)
    cm.offsets = cm.offsets * 100
    cm.values[:, :3] *= 100
    write_bvh(tmp_path / "cm.bvh", cm)
    a = import_bvh(tmp_path / "cm.bvh", floor="keep")
    assert a.info["scale_m_per_unit"] == pytest.approx(0.01, rel=1e-6)
    assert (a.joints - joints).norm(dim=-1).max() < 1e-4
    # the same take z-up: the whole world turned by +90 degrees about x (file y -> z), so every offset and
    # root position turns and every local rotation is conjugated
    T = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    zup = to_bvh(root, rot6d)
    zup.offsets = zup.offsets @ T.T
    zup.values[:, :3] = zup.values[:, :3] @ T.T
    for j in range(NUM_JOINTS):
        c = zup.columns(j)[-3:]
        zup.values[:, c] = matrix_to_euler(T @ euler_to_matrix(zup.values[:, c], "ZYX") @ T.T, "ZYX")
    write_bvh(tmp_path / "zup.bvh", zup)
    z = import_bvh(tmp_path / "zup.bvh", floor="keep")
    assert z.info["up"] == "z"
    # a z-up file keeps its axes: its forward (our x) is the y-up file's -y, i.e. the motion turned -90 deg
    turn = torch.tensor([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    assert (z.joints - joints @ turn.T).norm(dim=-1).max() < 1e-4


# --- resampling ----------------------------------------------------------------------------------


def moving_bvh(fps, seconds):
    """The exported skeleton with its root sliding along +z at 1 unit/s and its left knee bending at 90 deg/s."""
    n = int(round(seconds * fps)) + 1
    t = np.arange(n) / fps
    b = to_bvh(torch.zeros(2, 3), torch.tensor([1.0, 0, 0, 0, 1, 0]).expand(2, NUM_JOINTS, 6))
    vals = np.zeros((n, b.values.shape[1]))
    vals[:, 2] = t                                   # Zposition
    knee = b.columns(b.names.index("LeftLeg"))
    vals[:, knee[2]] = 90 * t                        # Xrotation (ZYX order: the last channel)
    b.values, b.frame_time = vals, 1.0 / fps
    return b, t


@pytest.mark.parametrize("fps_in", [120, 50])
def test_resampling_to_30_fps(tmp_path, fps_in):
    b, _ = moving_bvh(fps_in, 1.0)
    write_bvh(tmp_path / "m.bvh", b)
    m = import_bvh(tmp_path / "m.bvh", floor="keep")
    assert m.frames == 31 and m.info["source_fps"] == pytest.approx(fps_in)
    t = np.arange(31) / 30
    np.testing.assert_allclose(m.root[:, 0].numpy(), t, atol=1e-5)       # file +z is our +x
    # the knee angle at each 30 fps frame: the angle between thigh and shin
    hip, knee, ankle = (m.joints[:, JOINT_INDEX[n]] for n in ("left_hip", "left_knee", "left_ankle"))
    cos = torch.nn.functional.cosine_similarity(knee - hip, ankle - knee, dim=-1).clamp(-1, 1)
    np.testing.assert_allclose(np.degrees(np.arccos(cos.numpy())), 90 * t, atol=1e-2)


# --- maps ----------------------------------------------------------------------------------------


def test_mixamo_prefix_and_a_custom_map(tmp_path, clip):
    root, rot6d, joints = clip
    b = to_bvh(root, rot6d)
    b.names = [f"mixamorig:{n}" for n in b.names]
    write_bvh(tmp_path / "p.bvh", b)
    assert (import_bvh(tmp_path / "p.bvh", floor="keep").joints - joints).norm(dim=-1).max() < 1e-4
    b.names = [f"j{i}" for i in range(NUM_JOINTS)]
    write_bvh(tmp_path / "c.bvh", b)
    from data_synth.skeleton import JOINT_NAMES
    custom = {n: f"j{i}" for i, n in enumerate(JOINT_NAMES)}
    assert (import_bvh(tmp_path / "c.bvh", joint_map=custom, floor="keep").joints - joints).norm(dim=-1).max() < 1e-4
    with pytest.raises(RetargetError, match="not mapped|cannot place"):
        import_bvh(tmp_path / "c.bvh")                # no built-in map fits j0, j1, ...
    with pytest.raises(RetargetError, match="does not have: \\['tail'\\]"):
        import_bvh(tmp_path / "c.bvh", joint_map=dict(custom, tail="j3"))
    with pytest.raises(RetargetError, match="unknown joint map 'smpl'"):
        import_bvh(tmp_path / "c.bvh", joint_map="smpl")


def test_cmu_style_take_with_no_collar_retargets(tmp_path):
    """A small CMU-named skeleton (bvh11 naming: lowerback, Chest, Chest2, zero-length collars), arms down
    in its rest pose, in CMU's own units: the body stands, bones keep their directions."""
    text = CMU_LIKE
    p = tmp_path / "cmu.bvh"
    p.write_text(text)
    m = import_bvh(p)
    assert m.info["joint_map"] == "cmu_bvh11" and m.info["up"] == "y"
    assert set(m.info["unmatched"]) == {"left_collar", "right_collar"}
    err = retarget_error(m)
    assert err["bone_dir_err_deg"] < 5
    # the rest pose (frame 0) stands upright with the arms hanging: wrists below the shoulders
    j = m.joints[0]
    assert j[JOINT_INDEX["head"], 2] > 1.4 and j[JOINT_INDEX["left_wrist"], 2] < j[JOINT_INDEX["left_shoulder"], 2] - 0.3
    assert j[[JOINT_INDEX["left_ankle"], JOINT_INDEX["right_ankle"]], 2].min() == pytest.approx(0.08, abs=0.01)


# --- bad files -----------------------------------------------------------------------------------


def _bad(tmp_path, text, name="bad.bvh"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("edit, line, what", [
    (lambda t: t[:-20], 25, "the file ends inside this frame (truncated?)"),          # cut mid-frame
    (lambda t: t.rsplit("\n", 2)[0] + "\n", None, "declares 2 frames, the file has 1"),
    (lambda t: t.replace("CHANNELS 3 ZXY".replace("ZXY", "Zrotation Xrotation Yrotation"),
                         "CHANNELS 4 Zrotation Xrotation Yrotation", 1), 9, "declares 4 channels but names 3"),
    (lambda t: t.replace("1 2 3 ", "1 2 x3 ", 1), 24, "'x3' is not a number"),
    (lambda t: t.replace("1 2 3 ", "1 2 nan ", 1), 24, "value 2 (joint 'A' Zposition) is nan"),
    (lambda t: t.replace("1 2 3 ", "1 2 ", 1), 24, "frame 0 has 11 values; the hierarchy declares 12"),
    (lambda t: t.replace("OFFSET 0 1 0", "OFFSET 0 1"), 8, "OFFSET needs 3 numbers, found 2"),
    (lambda t: t.replace("Frames: 2", "Frames: two"), 22, "frame count 'two' is not an integer"),
    (lambda t: t.replace("Frame Time: ", "Frame Time: -"), 23, "frame time must be positive"),
    (lambda t: t.replace("JOINT B", "BONE B"), 6, "unexpected 'BONE'"),
    (lambda t: "MOTION\n" + t, 1, "starts with HIERARCHY"),
])
def test_malformed_files_name_the_file_line_and_fault(tmp_path, edit, line, what):
    p = _bad(tmp_path, edit(three_joint_bvh()))
    with pytest.raises(BVHError) as e:
        read_bvh(p)
    msg = str(e.value)
    assert str(p) in msg and what in msg
    if line is not None:
        assert f"line {line}:" in msg and e.value.line == line


def test_missing_file_and_a_joint_the_map_needs(tmp_path, clip):
    with pytest.raises(BVHError, match="nope.bvh: cannot be read"):
        read_bvh(tmp_path / "nope.bvh")
    root, rot6d, _ = clip
    text = to_bvh(root, rot6d)
    text.names[text.names.index("LeftForeArm")] = "LeftElbowThing"
    write_bvh(tmp_path / "noelbow.bvh", text)
    with pytest.raises(RetargetError) as e:
        import_bvh(tmp_path / "noelbow.bvh", joint_map="mixamo")
    msg = str(e.value)
    assert "noelbow.bvh" in msg and "left_elbow <- LeftForeArm" in msg and "LeftElbowThing" in msg
    with pytest.raises(ValueError, match="up must be"):
        import_bvh(tmp_path / "noelbow.bvh", up="x")
    with pytest.raises(ValueError, match="order must be one of"):
        to_bvh(root, rot6d, order="XXY")
    with pytest.raises(ValueError, match="NaN|finite"):
        to_bvh(root * float("nan"), rot6d)


# --- a dataset from real files --------------------------------------------------------------------


def test_import_cli_writes_a_dataset_the_trainers_read(tmp_path, clip):
    from purposer_lite.mocap.__main__ import main

    root, rot6d, _ = clip
    long_root = torch.cat([root + torch.tensor([0.02 * i, 0, 0]) for i in range(3)])     # 3 x 64 frames
    long_rot = rot6d.repeat(3, 1, 1)
    export_bvh(tmp_path / "takes" / "a.bvh", long_root, long_rot)
    export_bvh(tmp_path / "takes" / "sub" / "b.bvh", long_root.flip(0), long_rot.flip(0))
    assert main(["import", str(tmp_path / "takes"), "--out", str(tmp_path / "ds"), "--stride", "16"]) == 0
    ds = load(tmp_path / "ds", verify=True)
    man = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert [s["file"].rsplit("/", 1)[-1] for s in man["sources"]] == ["a.bvh", "b.bvh"]
    w = windows(192, WindowConfig(stride=16))
    assert len(ds.train["root"]) == 2 * len(w["train"]) and len(ds.test["root"]) == 2 * len(w["test"])
    # test windows start after the last train window ends: no frame is in both
    assert min(w["test"]) >= max(w["train"]) + 64
    # canonical: each window starts at the origin facing +x, and FK of its rotations gives its joints
    assert ds.train["root"][:, 0, :2].abs().max() < 1e-5
    from purposer_lite.features import motion_joints
    assert (motion_joints(ds.train["root"], ds.train["rot6d"]) - ds.train["joints"]).norm(dim=-1).max() < 1e-4
    assert ds.manifest["config"]["frames"] == 64 and ds.frames == 64
    # an empty floor: the scene has no furniture
    assert ds.scene(0).objects == []
    # bad input: a folder without BVH files, a take too short for two windows
    (tmp_path / "empty").mkdir()
    assert main(["import", str(tmp_path / "empty"), "--out", str(tmp_path / "x")]) == 2
    export_bvh(tmp_path / "short.bvh", root, rot6d)
    assert main(["import", str(tmp_path / "short.bvh"), "--out", str(tmp_path / "x")]) == 2


def test_take_splits_feed_the_auto_encoder(tmp_path, clip):
    from purposer_lite.train_vq import evaluate_vq, finetune_vq

    sp = take_splits(import_bvh(tripled_take(tmp_path / "a.bvh", clip)), WindowConfig(stride=16))
    vq = small_vq(0, sp["train"])
    before = {k: v.clone() for k, v in vq.state_dict().items()}
    tuned, info = finetune_vq(vq, sp["train"], steps=3, progress=False)
    assert info["steps"] == 3 and set(evaluate_vq(tuned, sp["test"])) >= {"mpjpe_cm"}
    assert all(torch.equal(v, vq.state_dict()[k]) for k, v in before.items())        # the original is untouched
    assert any(not torch.equal(v, tuned.state_dict()[k]) for k, v in before.items())
    assert info["weight_decay"] == 1.0                                                # FINETUNE_WEIGHT_DECAY
    # the decay is applied: a strong one shrinks the weights far more than the three Adam steps move them
    plain, _ = finetune_vq(vq, sp["train"], steps=3, progress=False, weight_decay=0.0)
    strong, info = finetune_vq(vq, sp["train"], steps=3, progress=False, weight_decay=100.0)
    def norm(m, matrices: bool):
        return torch.sqrt(sum((p.detach() ** 2).sum() for n, p in m.named_parameters()
                              if (p.dim() >= 2 and not n.startswith("quantizer.")) == matrices))
    assert info["weight_decay"] == 100.0 and norm(strong, True) < 0.8 * norm(plain, True)
    # the biases and the codebooks are not decayed: they move only as much as the Adam steps take them
    assert 0.9 < norm(strong, False) / norm(plain, False) < 1.1
    for bad in (-1.0, float("nan"), True, "1"):
        with pytest.raises(ValueError, match="weight_decay"):
            finetune_vq(vq, sp["train"], steps=1, progress=False, weight_decay=bad)


# A CMU-named skeleton in the layout of ../shared/mocap's take (bvh11 naming), rest pose arms down, 2 frames.
CMU_LIKE = """HIERARCHY
ROOT Hips
{
OFFSET 0 0 0
CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
JOINT LHipJoint
{
OFFSET 0 0 0
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT LeftHip
{
OFFSET 1.25 -1.64 0.72
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT LeftKnee
{
OFFSET 2.49 -6.85 0
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT LeftAnkle
{
OFFSET 2.37 -6.51 0
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT LeftToe
{
OFFSET 0.15 -0.41 2.21
CHANNELS 3 Zrotation Yrotation Xrotation
End Site
{
OFFSET 0 0 1.13
}
}
}
}
}
}
JOINT RHipJoint
{
OFFSET 0 0 0
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT RightHip
{
OFFSET -1.18 -1.64 0.72
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT RightKnee
{
OFFSET -2.47 -6.77 0
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT RightAnkle
{
OFFSET -2.38 -6.55 0
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT RightToe
{
OFFSET -0.17 -0.48 2.03
CHANNELS 3 Zrotation Yrotation Xrotation
End Site
{
OFFSET 0 0 1.05
}
}
}
}
}
}
JOINT lowerback
{
OFFSET 0 0 0
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT Chest
{
OFFSET 0 1.99 0
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT Chest2
{
OFFSET 0 1.99 0
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT lowerneck
{
OFFSET 0 0 0
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT Neck
{
OFFSET 0 1.61 0.1
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT Head
{
OFFSET 0 1.6 0
CHANNELS 3 Zrotation Yrotation Xrotation
End Site
{
OFFSET 0 1.63 0
}
}
}
}
JOINT LeftCollar
{
OFFSET 0 0 0
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT LeftShoulder
{
OFFSET 3.05 1.47 0
CHANNELS 3 Zrotation Xrotation Yrotation
JOINT LeftElbow
{
OFFSET 0 -4.25 0
CHANNELS 3 Zrotation Xrotation Yrotation
JOINT LeftWrist
{
OFFSET 0 -3.28 0
CHANNELS 3 Zrotation Xrotation Yrotation
End Site
{
OFFSET 0 -0.66 0
}
}
}
}
}
JOINT RightCollar
{
OFFSET 0 0 0
CHANNELS 3 Zrotation Yrotation Xrotation
JOINT RightShoulder
{
OFFSET -3.05 1.47 0
CHANNELS 3 Zrotation Xrotation Yrotation
JOINT RightElbow
{
OFFSET 0 -4.25 0
CHANNELS 3 Zrotation Xrotation Yrotation
JOINT RightWrist
{
OFFSET 0 -3.28 0
CHANNELS 3 Zrotation Xrotation Yrotation
End Site
{
OFFSET 0 -0.66 0
}
}
}
}
}
}
}
}
}
MOTION
Frames: 2
Frame Time: 0.0083333
""" + "\n".join(" ".join(["0", "17", "0"] + ["0"] * 75) for _ in range(2)) + "\n"


def _motion(root, rot6d):
    """An ImportedMotion of our own motion (its joints by forward kinematics, the source = its joints)."""
    from purposer_lite.features import motion_joints
    from purposer_lite.mocap.retarget import ImportedMotion

    j = motion_joints(root[None], rot6d[None])[0]
    return ImportedMotion(root.clone(), rot6d.clone(), j, j.clone(), dict(frames=len(root)))


def test_time_scaled_plays_the_take_faster_and_slower(clip):
    root, rot6d, _ = clip
    m = _motion(root, rot6d)
    same = time_scaled(m, 1.0)
    assert torch.allclose(same.joints, m.joints, atol=1e-6) and same.frames == m.frames
    fast = time_scaled(m, 2.0)                        # every other frame
    assert fast.frames == 32 and torch.allclose(fast.joints, m.joints[::2], atol=1e-5)
    assert torch.allclose(fast.source, m.joints[::2], atol=1e-5)
    slow = time_scaled(m, 0.5, frames=40)             # the first 40 frames, twice as long
    assert slow.frames == 79 and torch.allclose(slow.joints[::2], m.joints[:40], atol=1e-5)
    mid = 0.5 * (m.root[10] + m.root[11])             # in between: the root halfway
    assert torch.allclose(slow.root[21], mid, atol=1e-6)
    for bad in (0, -1.0, float("nan"), True, "2"):
        with pytest.raises(ValueError, match="speed must be a positive number"):
            time_scaled(m, bad)
    with pytest.raises(ValueError, match="frames must be an integer"):
        time_scaled(m, 1.0, frames=1000)


def _take_with_raised_test_frames(clip, cfg):
    """A 256-frame take whose test frames hold the body half a metre up: ``(motion, root, first test frame)``."""
    root, rot6d, _ = clip
    root, rot6d = root.repeat(4, 1), rot6d.repeat(4, 1, 1)
    cut = windows(len(root), cfg)["test"][0]
    root = root.clone()
    root[cut:, 2] += 0.5
    return _motion(root, rot6d), root, cut


def test_time_scaled_train_windows_never_hold_a_test_frame(clip):
    cfg = WindowConfig(stride=16)
    m, root, cut = _take_with_raised_test_frames(clip, cfg)
    plain = take_splits(m, cfg, speeds=(), mirror=False)
    aug = take_splits(m, cfg, speeds=(0.5, 2.0), mirror=False)
    own = len(windows(m.frames, cfg)["train"])
    assert len(plain["train"]["root"]) == own
    for k in plain["test"]:                                         # test windows: the same whatever the speeds
        assert torch.equal(plain["test"][k], aug["test"][k])
        assert torch.equal(plain["train"][k], aug["train"][k][:own])  # the take's own windows come first
    n = lambda frames: len(range(0, frames - cfg.frames + 1, cfg.stride))
    assert len(aug["train"]["root"]) == own + n(2 * cut - 1) + n((cut - 1) // 2 + 1)
    low = root[:cut, 2].max() + 1e-4
    assert aug["train"]["root"][..., 2].max() < low < aug["test"]["root"][..., 2].max()
    from purposer_lite.features import motion_joints                # each window is a body: FK gives its joints
    assert (motion_joints(aug["train"]["root"], aug["train"]["rot6d"]) - aug["train"]["joints"]).norm(dim=-1).max() < 1e-4


def test_bench_mocap_speeds_argument():
    import argparse

    from purposer_lite.bench import speeds_arg

    assert speeds_arg("0.8,1.25") == (0.8, 1.25) and speeds_arg("none") == () and speeds_arg("2") == (2.0,)
    for bad in ("0,1", "-1", "fast", "1,,2", "inf"):
        with pytest.raises(argparse.ArgumentTypeError, match="speeds must be"):
            speeds_arg(bad)


def test_bench_mocap_weight_decay_argument(capsys):
    import argparse

    from purposer_lite.bench import decay_arg, main

    assert decay_arg("0") == 0.0 and decay_arg("1.5") == 1.5
    for bad in ("-1", "much", "nan", "inf"):
        with pytest.raises(argparse.ArgumentTypeError, match="weight decay must be"):
            decay_arg(bad)
    with pytest.raises(SystemExit):                       # argparse names the option and the value
        main(["mocap", "--bvh", "x.bvh", "--finetune-weight-decay", "-2"])
    assert "--finetune-weight-decay" in capsys.readouterr().err


def test_mirrored_is_the_mirror_image_and_undoes_itself(clip):
    root, rot6d, _ = clip
    m = _motion(root, rot6d)
    flip = torch.tensor([1.0, -1.0, 1.0])
    assert MIRROR_JOINTS[JOINT_INDEX["left_wrist"]] == JOINT_INDEX["right_wrist"]
    assert MIRROR_JOINTS[JOINT_INDEX["spine2"]] == JOINT_INDEX["spine2"]
    im = mirrored(m)
    assert im.info["mirrored"] and not m.info.get("mirrored")
    # forward kinematics of the mirrored rotations is the mirror image of the joints, left and right swapped
    assert (im.joints - m.joints[:, list(MIRROR_JOINTS)] * flip).norm(dim=-1).max() < 1e-5
    assert (im.source - m.source[:, list(MIRROR_JOINTS)] * flip).norm(dim=-1).max() < 1e-5
    assert not torch.allclose(im.joints, m.joints, atol=1e-2)       # the clip is not its own mirror image
    back = mirrored(im)
    for k in ("root", "rot6d", "joints", "source"):
        assert torch.allclose(getattr(back, k), getattr(m, k), atol=1e-5), k
    assert not back.info["mirrored"]


def test_take_splits_add_mirror_images_of_the_train_windows_only(clip):
    cfg = WindowConfig(stride=16)
    m, root, cut = _take_with_raised_test_frames(clip, cfg)
    plain = take_splits(m, cfg, speeds=(2.0,), mirror=False)
    both = take_splits(m, cfg, speeds=(2.0,))                       # mirror images by default
    n = len(plain["train"]["root"])
    assert len(both["train"]["root"]) == 2 * n
    for k in plain["test"]:
        assert torch.equal(plain["test"][k], both["test"][k])       # test windows: never mirrored
        assert torch.equal(plain["train"][k], both["train"][k][:n])  # the originals come first
    assert both["train"]["root"][..., 2].max() < root[:cut, 2].max() + 1e-4   # no test frame in a mirror image
    from purposer_lite.features import motion_joints
    img = both["train"]
    assert (motion_joints(img["root"], img["rot6d"]) - img["joints"]).norm(dim=-1).max() < 1e-4
    # a mirror image's wrists trade places: the left wrist's height follows the original's right wrist
    lw, rw = JOINT_INDEX["left_wrist"], JOINT_INDEX["right_wrist"]
    assert torch.allclose(img["joints"][n, :, lw, 2], img["joints"][0, :, rw, 2], atol=1e-4)


def test_bench_mocap_pretrain_seeds(tmp_path, clip, monkeypatch, capsys):
    """``--pretrain-seeds``: each seed's auto-encoder is pretrained with that seed, fine-tuned as the default one
    is, and the spread is the spread of those errors; a bad list is refused naming the option."""
    import argparse
    import statistics

    import purposer_lite.train_vq as tv
    from purposer_lite.bench import _over_pretraining, main, seeds_arg

    assert seeds_arg("1,2") == (1, 2) and seeds_arg("7") == (7,)
    for bad in ("1,1", "one", "-1", "1,,2"):
        with pytest.raises(argparse.ArgumentTypeError, match="seeds must"):
            seeds_arg(bad)
    with pytest.raises(SystemExit):
        main(["mocap", "--bvh", "x.bvh", "--pretrain-seeds", "2,2"])
    assert "--pretrain-seeds" in capsys.readouterr().err

    sp = take_splits(import_bvh(tripled_take(tmp_path / "a.bvh", clip)), WindowConfig(stride=16))
    asked = []

    def pretrained(ds, train, **kw):             # a tiny model per seed, its weights drawn from that seed
        asked.append(train.seed)
        return small_vq(train.seed, sp["train"]), {}

    monkeypatch.setattr(tv, "pretrained_vq", pretrained)
    args = argparse.Namespace(pretrain_seeds=(0, 3, 5), finetune_steps=2, seed=0, json=True, device="cpu")
    out = _over_pretraining(args, None, sp, 1.0, 9.5)
    assert asked == [3, 5]                                    # seed 0 is the default model, measured already
    assert out["seeds"] == [0, 3, 5] and out["mpjpe_cm_finetuned"][0] == 9.5
    errs = out["mpjpe_cm_finetuned"]
    assert len(set(errs)) == 3 and all(e > 0 for e in errs)   # two other models, two other errors
    assert out["mean"] == pytest.approx(statistics.fmean(errs), abs=2e-3)
    assert out["std"] == pytest.approx(statistics.stdev(errs), abs=2e-3)
    assert out["min"] == min(errs) and out["max"] == max(errs) and out["finetune_seed"] == 0


def _posed(frames, bent=()):
    """``(T, 22, 6)`` rotations: every joint at rest, each joint named in ``bent`` turned 30 degrees about z."""
    from data_synth.rotations import matrix_to_rot6d, rot_z

    R = torch.eye(3).repeat(frames, NUM_JOINTS, 1, 1)
    for name in bent:
        R[:, JOINT_INDEX[name]] = rot_z(torch.tensor(torch.pi / 6))
    return matrix_to_rot6d(R)


def test_pose_novelty_known_answers():
    """The nearest train pose, by the mean angle over a part's joints: 30 degrees at one elbow is 30 / 4 for its
    arm and 30 / 21 for the body; a pose seen in pieces counts as new for the body only; mirror images count as
    seen only with ``mirror``."""
    from purposer_lite.mocap.dataset import BODY_PARTS, pose_novelty

    cfg = WindowConfig()                                # 160 frames: train 0-95, one test window 96-159
    root = torch.zeros(160, 3)
    at_rest = _posed(96)

    def take(train_rot, test_rot):
        return _motion(root, torch.cat([train_rot, test_rot]))

    out = pose_novelty(take(at_rest, _posed(64, ["right_elbow"])), cfg, mirror=False)
    assert out["frames"] == dict(train=96, test=64) and not out["mirrored"]
    assert out["body"]["mean"] == out["body"]["max"] == pytest.approx(30 / 21, abs=0.01)
    assert out["each_joint"]["mean"] == pytest.approx(30 / 21, abs=0.01)
    assert out["parts"]["right_arm"]["max"] == pytest.approx(7.5, abs=0.01)
    assert set(out["parts"]) == set(BODY_PARTS)
    assert all(v["max"] < 0.01 for k, v in out["parts"].items() if k != "right_arm")

    # both elbows bent at test; train frames bend one or the other: each joint was seen, the pose was not
    pieces = torch.cat([_posed(48, ["right_elbow"]), _posed(48, ["left_elbow"])])
    out = pose_novelty(take(pieces, _posed(64, ["right_elbow", "left_elbow"])), cfg, mirror=False)
    assert out["each_joint"]["max"] < 0.01
    assert out["body"]["mean"] == pytest.approx(30 / 21, abs=0.01)
    assert out["parts"]["right_arm"]["max"] < 0.01 and out["parts"]["left_arm"]["max"] < 0.01

    # the test part is the mirror image of the train part: seen with mirror images, 30 degrees twice without
    m = take(_posed(96, ["right_elbow"]), mirrored(_motion(root[:64], _posed(64, ["right_elbow"]))).rot6d)
    assert pose_novelty(m, cfg)["body"]["max"] < 0.01
    plain = pose_novelty(m, cfg, mirror=False)
    assert plain["body"]["mean"] == pytest.approx(60 / 21, abs=0.01)
    assert plain["parts"]["left_arm"]["mean"] == plain["parts"]["right_arm"]["mean"] == pytest.approx(7.5, abs=0.01)
    with pytest.raises(ValueError, match="fewer than two windows"):
        pose_novelty(_motion(root[:100], _posed(100)), cfg)


def test_bench_mocap_prints_the_named_figures(tmp_path, clip, monkeypatch, capsys):
    """``bench mocap --json`` end to end, with a small stand-in for the cached auto-encoder: the fields the issue
    names, the fine-tune's budget, and the test part's pose novelty, which is :func:`pose_novelty`'s."""
    import data_synth.dataset as dd
    import purposer_lite.train_vq as tv
    from purposer_lite.bench import main
    from purposer_lite.mocap.dataset import pose_novelty

    path = tripled_take(tmp_path / "a.bvh", clip)
    monkeypatch.setattr(dd, "load_or_build", lambda *a, **k: None)
    monkeypatch.setattr(tv, "pretrained_vq", lambda ds, **kw: (small_vq(), {"path": "stand-in"}))
    assert main(["mocap", "--bvh", str(path), "--finetune-steps", "2", "--speeds", "none", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for k in ("frames", "seconds", "retarget_err_cm", "foot_skate", "mpjpe_cm", "mpjpe_cm_finetuned"):
        assert isinstance(out[k], (int, float)) and out[k] == out[k], k
    assert out["frames"] == 192 and out["retarget_err_cm"] < 0.5
    assert out["finetune"]["steps"] == 2 and out["windows"]["speeds"] == [] and out["windows"]["mirrored"]
    assert out["test_pose_novelty_deg"] == json.loads(json.dumps(pose_novelty(import_bvh(path))))
