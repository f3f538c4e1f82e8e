"""Training under torchrun: 2 gloo processes on the CPU give the weights one process gets on the same
global batches (purposer_lite.distributed)."""
import json
import os
import shutil
import socket
import subprocess
import sys

import pytest
import torch

from purposer_lite.conditioning import Conditions
from purposer_lite.distributed import World

# float32 gradients summed in another order (per shard, then averaged by DDP): a few ulps per step
TOLERANCE = 1e-5
# except the PointNet's MLP: its max over points hands each channel's gradient to one winning point, and two points
# within rounding of each other can swap (measured: 1.4e-4 on the interaction GPT after 10 steps, every other
# parameter under 1e-6); that the shards' gradients average to the global batch's exactly is
# test_shard_gradients_average_to_the_global_batch's
POINTNET, POINTNET_TOLERANCE = "scene_enc.mlp.", 1e-3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _train(args, cache, nproc):
    env = dict(os.environ, PURPOSER_LITE_CACHE=str(cache), OMP_NUM_THREADS="1")
    launch = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(nproc), "--master_addr",
              "127.0.0.1", "--master_port", str(_free_port()), "-m", "purposer_lite.train"] if nproc > 1 else [sys.executable, "-m", "purposer_lite.train"]
    # Retried, with a new port: a free port can be taken by another process before torchrun binds it; and gloo
    # has been seen (once in CI, never in 100 runs here) to abort a rank at exit with "terminate called without
    # an active exception" after the run's work was done (see distributed.teardown)
    flaky = ("address already in use", "terminate called without an active exception")
    for _ in range(3):
        r = subprocess.run(launch + args, capture_output=True, text=True, env=env, timeout=240)
        if r.returncode == 0 or nproc == 1 or not any(f in r.stderr.lower() for f in flaky):
            break
        shutil.rmtree(cache, ignore_errors=True)     # a run that got as far as its checkpoint must not be read back
        launch[launch.index("--master_port") + 1] = str(_free_port())
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def _state(path):
    return torch.load(path, weights_only=True)["state_dict"]


# steps per stage. The auto-encoder's: 2. Its shards' gradients average to the global batch's to rounding
# (test_vq_shard_gradients_average_to_the_global_batch), but each step moves encoder outputs that lie within
# rounding of the border between two codes, and one that goes to the other code moves that code by a whole
# update: measured on the debug preset, 3e-7 after 2 steps, 2e-4 after 4
STEPS = {"vq": 2, "gpt": 10, "targets": 10}


def test_two_gloo_processes_train_what_one_process_trains(debug_dataset_dir, tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    vq = []
    for stage in (["vq"], ["gpt", "--config", "interaction"], ["targets"]):
        extra = vq if stage[0] == "gpt" else []
        data = ["--data", str(debug_dataset_dir), "--steps", str(STEPS[stage[0]])]
        a, b = _train(stage + data + extra, one, 1), _train(stage + data + extra, two, 2)
        # each rank trained on its half of every global batch
        assert b["batch_per_rank"] * 2 == a["batch_per_rank"]
        assert a["world_size"] == 1 and b["world_size"] == 2 and not b["cached"]
        assert b["max_rank_gap"] == 0.0, f"{stage[0]}: the two ranks' parameters differ by {b['max_rank_gap']}"
        # the same cache key: the number of processes is not part of what the weights depend on
        assert os.path.basename(a["checkpoint"]) == os.path.basename(b["checkpoint"])
        sa, sb = _state(a["checkpoint"]), _state(b["checkpoint"])
        gaps = {k: float((sa[k].double() - sb[k].double()).abs().max()) for k in sa}
        gap = max(v for k, v in gaps.items() if not k.startswith(POINTNET))
        assert gap < TOLERANCE, f"{stage[0]}: 2 processes and 1 process differ by {gap}"
        assert max([v for k, v in gaps.items() if k.startswith(POINTNET)], default=0.0) < POINTNET_TOLERANCE
        if stage == ["vq"]:
            vq = ["--vq", a["checkpoint"]]         # both GPT runs read the indices of one auto-encoder


def test_world_shards_a_global_batch():
    x = torch.arange(12).view(6, 2)
    assert torch.equal(World(1, 3).shard(x), x[2:4]) and torch.equal(World(0, 1).shard(x), x)
    c = Conditions(action=torch.arange(6), goal=torch.zeros(6, 2))
    assert torch.equal(World(2, 3).shard(c).action, torch.tensor([4, 5]))
    with pytest.raises(ValueError, match="does not split evenly over 4 processes"):
        World(0, 4).shard(x)


def test_train_cli_rejects_bad_arguments(debug_dataset_dir, tmp_path, capsys):
    from purposer_lite.train import main

    with pytest.raises(SystemExit):
        main(["vq", "--data", str(debug_dataset_dir), "--device", "tpu"])
    assert "not a torch device: 'tpu'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["vq", "--data", str(debug_dataset_dir), "--device", "meta"])
    assert "only cpu and cuda" in capsys.readouterr().err
    if not torch.cuda.is_available():
        with pytest.raises(SystemExit):
            main(["vq", "--data", str(debug_dataset_dir), "--device", "cuda"])
        assert "no CUDA device" in capsys.readouterr().err
    assert main(["vq", "--data", str(tmp_path / "missing")]) == 1
    assert "no dataset directory" in capsys.readouterr().err


def test_shard_gradients_average_to_the_global_batch(debug_dataset):
    """What DDP computes (each rank's loss on its shard, gradients averaged) is the global batch's gradient, in
    float64 to 1e-12: conditions, corrupted inputs and the odometry's displacements are sharded row for row."""
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.conditioning import conditions_from_split
    from purposer_lite.gpt import GPTConfig, PurposerGPT
    from purposer_lite.gpt import step_displacements
    from purposer_lite.train_gpt import encode_split, gpt_config_for

    torch.manual_seed(0)
    vq = MotionVQ(VQConfig(width=16, blocks=1, groups=2, codes=8, code_dim=2)).eval()
    split = debug_dataset.train
    idx = encode_split(vq, split)[:16]
    cond = conditions_from_split(split, idx.shape[1], vq=vq).index(slice(0, 16))
    cond = Conditions(**{k: (v.double() if v is not None and v.is_floating_point() else v) for k, v in cond.__dict__.items()})
    disp = step_displacements(split["root"][:16], idx.shape[1]).double()
    m = PurposerGPT(gpt_config_for(vq, debug_dataset.frames, GPTConfig.interaction(n_layer=1, n_embd=16, n_head=2,
                                                                                   point_width=8))).double().train()

    def grads(world):
        m.zero_grad()
        m.nll(world.shard(idx), world.shard(cond), inputs=world.shard(idx), displacement=world.shard(disp)).backward()
        return [p.grad.clone() for p in m.parameters() if p.grad is not None]
    full, halves = grads(World(0, 1)), [grads(World(r, 2)) for r in (0, 1)]
    assert max(float((a - (b + c) / 2).abs().max()) for a, b, c in zip(full, *halves)) < 1e-12


def test_vq_shard_gradients_average_to_the_global_batch(debug_dataset):
    """Every term of the auto-encoder's loss, on two halves of a batch, averages (as DDP does) to its gradient on
    the whole batch; the planted-foot term divides by its share of the whole batch's planted count for that
    (train_vq.planted_count), since the halves hold different numbers of planted frames."""
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.train_vq import planted_count, vq_losses

    torch.manual_seed(0)
    d = {k: debug_dataset.train[k][:8] for k in ("root", "rot6d", "joints", "foot_contact")}
    contact = d["foot_contact"].bool()
    assert planted_count(contact[:4]) != planted_count(contact[4:])         # the halves differ: the case at stake
    m = MotionVQ(VQConfig(width=32, blocks=1, groups=2, codes=8, code_dim=4))
    m.normalizer.fit(m.raw_features(d["root"], d["rot6d"]))
    x = m.features(d["root"], d["rot6d"])
    share = planted_count(contact) / 2
    for terms in (dict(w_pos=20.0), dict(w_pos=0.0, w_vel=50.0), dict(w_pos=0.0, w_acc=50.0), dict(w_pos=0.0, w_foot=50.0)):
        def grads(sl, count=None):
            m.zero_grad()
            loss, _ = vq_losses(m, x[sl], d["root"][sl], d["joints"][sl], contact=contact[sl], foot_count=count, **terms)
            loss["loss"].backward()
            return torch.cat([p.grad.flatten() for p in m.parameters() if p.grad is not None])
        whole = grads(slice(0, 8))
        halves = (grads(slice(0, 4), share) + grads(slice(4, 8), share)) / 2
        assert (whole - halves).abs().max() < 1e-5 * max(1.0, float(whole.abs().max())), terms
