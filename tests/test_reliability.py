"""Faults injected on purpose: builds and checkpoint writes that stop part-way, two writers of one
output, malformed dataset folders, hostile titles, and bad arguments to the public entry points.
Each must leave a complete old result or nothing that is reused, and give an error that names
what was wrong (docs/reliability.md)."""
import json
import multiprocessing as mp
import shutil

import numpy as np
import pytest
import torch

from data_synth import dataset
from data_synth.dataset import DatasetError, build, is_built, load
from data_synth.files import atomic_write, atomic_write_text, check_writable
from purposer_lite.checkpoint import CheckpointError, load_checkpoint, save_checkpoint


# --- builds that stop part-way -------------------------------------------------------------------
@pytest.fixture
def built(debug_dataset_dir, tmp_path):
    """A private copy of a complete debug build (seed 0)."""
    out = tmp_path / "ds"
    shutil.copytree(debug_dataset_dir, out)
    return out


def _fail_on(monkeypatch, name):
    """Make the build's write of ``name`` fail as a full disk would, after writing half of it."""
    real = dataset.atomic_write

    def failing(path, write):
        if path.name == name:
            def half(p):
                write(p)
                data = p.read_bytes()
                p.write_bytes(data[: len(data) // 2])
                raise OSError(28, "No space left on device")
            return real(path, half)
        return real(path, write)
    monkeypatch.setattr(dataset, "atomic_write", failing)


@pytest.mark.parametrize("name", ["train.pt", "test.pt", "scenes.json", "build_info.json", "manifest.json"])
def test_a_rebuild_that_fails_part_way_is_never_reused(built, monkeypatch, name):
    assert is_built(built, "debug", 0)
    _fail_on(monkeypatch, name)
    with pytest.raises(OSError, match="No space"):
        build(built, "debug", seed=1, workers=1, progress=False)
    monkeypatch.undo()
    # neither the old seed nor the new one is taken from the mixed folder
    assert not is_built(built, "debug", 0) and not is_built(built, "debug", 1)
    with pytest.raises(DatasetError, match="manifest.json"):
        load(built)
    assert not list(built.glob("*.tmp")) and not list(built.glob(".*.tmp")), "a temporary file was left behind"
    # the next build of seed 0 rebuilds (does not reuse) and gives the original data
    build(built, "debug", seed=0, workers=1, progress=False)
    assert is_built(built, "debug", 0)


def test_a_changed_data_file_is_not_reused_and_is_named(built):
    p = built / "train.pt"
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF                     # same size, one byte flipped
    p.write_bytes(bytes(data))
    assert not is_built(built, "debug", 0)
    with pytest.raises(DatasetError, match="train.pt does not match its checksum"):
        load(built, verify=True)
    p.write_bytes(bytes(data[:-100]))                # truncated: caught without reading the data
    with pytest.raises(DatasetError, match=r"train.pt has \d+ bytes, its manifest says"):
        load(built)


@pytest.mark.parametrize("damage,match", [
    (lambda d: (d / "manifest.json").write_text("[1, 2]"), "manifest.json is corrupt: a JSON object"),
    (lambda d: (d / "manifest.json").write_text("{not json"), "manifest.json is corrupt"),
    (lambda d: _edit_manifest(d, files=["train.pt"]), "field 'files' should be a dict"),
    (lambda d: _edit_manifest(d, config="tiny"), "field 'config' should be a dict"),
    (lambda d: _edit_manifest(d, seed="0"), "field 'seed' should be a int"),
    (lambda d: _edit_manifest(d, version=1), "data version 1"),
    (lambda d: _replace(d, "scenes.json", '{"id": 1}'), "scenes.json is corrupt"),
    (lambda d: _replace(d, "scenes.json", '[{"id": "a", "split": "train"}]'), "scenes.json is corrupt"),
    (lambda d: (d / "scenes.json").write_text("[]"), "scenes.json has 2 bytes, its manifest says"),
])
def test_malformed_dataset_folders_name_the_file(built, damage, match):
    damage(built)
    with pytest.raises(DatasetError, match=match):
        load(built)


def _replace(root, name, text):
    """Replace a file and record its new size (not its checksum) in the manifest: what gets past the size check."""
    (root / name).write_text(text)
    man = json.loads((root / "manifest.json").read_text())
    man["sizes"][name] = (root / name).stat().st_size
    (root / "manifest.json").write_text(json.dumps(man))


def _edit_manifest(root, **changes):
    man = json.loads((root / "manifest.json").read_text())
    man.update(changes)
    (root / "manifest.json").write_text(json.dumps(man))


def test_a_garbage_build_info_only_warns(built):
    (built / "build_info.json").write_text("\x00garbage")
    with pytest.warns(UserWarning, match="build_info.json is unreadable"):
        ds = load(built)
    assert ds.build_info == {} and len(ds) > 0


def test_a_split_file_of_another_format_is_named(built):
    torch.save({"root": torch.zeros(3, 4, 3)}, built / "test.pt")
    man = json.loads((built / "manifest.json").read_text())
    man["sizes"]["test.pt"] = (built / "test.pt").stat().st_size
    (built / "manifest.json").write_text(json.dumps(man))     # past the size check, as _replace
    with pytest.raises(DatasetError, match="test.pt does not hold a split of this format"):
        load(built)


# --- checkpoints and other writes --------------------------------------------------------------
def test_an_interrupted_checkpoint_write_keeps_the_old_one(tmp_path, monkeypatch):
    model = torch.nn.Linear(3, 2)
    path = save_checkpoint(tmp_path / "m.pt", "toy", {"n": 3}, model)
    before = path.read_bytes()

    def dies(obj, f, *a, **k):
        open(f, "wb").write(b"PK\x03\x04 half a zip")
        raise KeyboardInterrupt                      # the user pressed Ctrl-C mid-write
    monkeypatch.setattr(torch, "save", dies)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, "toy", {"n": 3}, torch.nn.Linear(3, 2))
    monkeypatch.undo()
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["m.pt"]
    assert load_checkpoint(path, "toy", {"n": 3})["config"] == {"n": 3}


def _writer(args):
    path, i = args
    for _ in range(30):
        atomic_write_text(path, f"writer {i}\n" * 2000)
    return i


def test_two_processes_writing_one_output_leave_one_complete_result(tmp_path):
    path = tmp_path / "out" / "metrics.json"
    with mp.get_context("fork").Pool(2) as pool:
        assert sorted(pool.map(_writer, [(path, 0), (path, 1)])) == [0, 1]
    text = path.read_text()
    assert text in ("writer 0\n" * 2000, "writer 1\n" * 2000)
    assert [p.name for p in path.parent.iterdir()] == ["metrics.json"], "temporary files were left behind"


def test_writes_to_a_directory_or_an_unwritable_place_fail_cleanly(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(IsADirectoryError, match="is a directory"):
        atomic_write_text(tmp_path / "d", "x")
    assert [p.name for p in tmp_path.iterdir()] == ["d"] and not list((tmp_path / "d").iterdir())
    (tmp_path / "f").write_text("")
    with pytest.raises(NotADirectoryError, match="not a directory"):
        check_writable(tmp_path / "f")
    with pytest.raises(OSError):
        atomic_write(tmp_path / "f" / "x.txt", lambda p: p.write_text("x"))


def test_the_gpt_cache_tells_two_autoencoders_apart(debug_dataset, tmp_path, monkeypatch):
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.gpt import GPTConfig
    from purposer_lite.train_gpt import GPTTrainConfig, pretrained_gpt

    monkeypatch.setenv("PURPOSER_LITE_CACHE", str(tmp_path / "cache"))
    cfg, train = GPTConfig.locomotion(n_layer=1, n_head=2, n_embd=32, point_width=16), GPTTrainConfig(steps=2, batch_size=4)
    vqs = []
    for seed, folder in ((0, "a"), (1, "b")):
        torch.manual_seed(seed)
        vq = MotionVQ(VQConfig(width=32, groups=3, codes=11, code_dim=4)).eval()
        vqs.append((vq, save_checkpoint(tmp_path / folder / "model.pt", "vq", vq.cfg.to_dict(), vq)))
    _, a = pretrained_gpt(debug_dataset, *vqs[0], cfg, train, progress=False)
    _, b = pretrained_gpt(debug_dataset, *vqs[1], cfg, train, progress=False)
    assert not b["cached"] and a["path"] != b["path"], "a GPT trained on one auto-encoder was reused for another"
    with pytest.raises(CheckpointError, match="is not a file"):
        pretrained_gpt(debug_dataset, vqs[0][0], tmp_path / "nowhere.pt", cfg, train, progress=False)


def test_export_html_title_cannot_break_out_of_its_script(scene, tmp_path):
    from purposer_lite.export import _PAGE, export_html

    root, rot = torch.zeros(4, 3), torch.zeros(4, 22, 6)
    rot[..., 0] = rot[..., 4] = 1
    title = 'x</script><script>alert("hi")</script>&'
    page = export_html(tmp_path / "m.html", scene, root, rot, title=title).read_text()
    assert page.count("</script>") == _PAGE.count("</script>")
    assert "<script>alert" not in page and "&lt;/script&gt;" in page
    blob = page[page.index("const DATA = ") + len("const DATA = "):].split(";\n", 1)[0]
    assert json.loads(blob)["title"] == title          # the JSON escapes decode to the same text
    for bad, match in [((torch.zeros(0, 3), torch.zeros(0, 22, 6)), "empty"),
                       ((torch.full((4, 3), float("nan")), rot), "NaN")]:
        with pytest.raises(ValueError, match=match):
            export_html(tmp_path / "bad.html", scene, *bad)
    assert not (tmp_path / "bad.html").exists()


# --- command lines -------------------------------------------------------------------------------
def test_demo_with_an_empty_command_list_is_an_error(tmp_path, capsys):
    from purposer_lite.__main__ import main

    assert main(["demo", "--out", str(tmp_path / "o"), "--commands", ""]) == 1
    assert "no commands given" in capsys.readouterr().err
    assert main(["demo", "--out", str(tmp_path / "o"), "--commands", ",".join(["sit:chair"] * 21)]) == 1
    assert "at most 20" in capsys.readouterr().err
    assert not (tmp_path / "o").exists(), "nothing is written for a rejected command line"


def test_demo_rejects_a_training_room_before_any_training(debug_dataset, tmp_path, monkeypatch):
    from purposer_lite import demo

    monkeypatch.setattr(demo, "load_or_build", lambda *a, **k: debug_dataset)
    monkeypatch.setattr(demo, "demo_models", lambda *a, **k: pytest.fail("models were loaded"))
    train_room = debug_dataset.scene_ids("train")[0]
    with pytest.raises(ValueError, match=f"--scene {train_room} is not a test room"):
        demo.run_demo(tmp_path / "o", "sit:chair", 0, train_room, progress=False, log=lambda *_: None)


@pytest.mark.parametrize("argv", [["table1", "--out", "FILE", "--budget", "tiny"],
                                  ["table2", "--out", "FILE/sub", "--budget", "tiny"]])
def test_tables_check_their_output_folder_before_training(tmp_path, capsys, argv, monkeypatch):
    from purposer_lite import experiments

    (tmp_path / "FILE").write_text("")
    monkeypatch.setattr(experiments, "table1", lambda *a, **k: pytest.fail("trained before checking --out"))
    monkeypatch.setattr(experiments, "table2", lambda *a, **k: pytest.fail("trained before checking --out"))
    argv = [a.replace("FILE", str(tmp_path / "FILE")) for a in argv]
    assert experiments.main(argv) == 1
    err = capsys.readouterr().err
    assert "output folder" in err and "not a directory" in err or "cannot write" in err, err


@pytest.mark.parametrize("module,argv", [
    ("purposer_lite.bench", ["gpt", "--seed", "-1"]),
    ("purposer_lite.bench", ["long", "--seed", "99999999999999999999"]),
    ("purposer_lite.experiments", ["table1", "--out", "x", "--seed", "abc"]),
    ("purposer_lite.__main__", ["demo", "--out", "x", "--seed", "-3"]),
    ("data_synth.cli", ["build", "--out", "x", "--seed", "4294967296"]),
])
def test_every_command_line_checks_its_seed(module, argv, capsys):
    import importlib

    with pytest.raises(SystemExit) as e:
        importlib.import_module(module).main(argv)
    assert e.value.code == 2 and "--seed" in capsys.readouterr().err


def test_long_term_checks_its_start_before_planning(scene):
    from purposer_lite.long_term import generate_long_term

    good_rot = torch.zeros(3, 22, 6)
    good_rot[..., 0] = good_rot[..., 4] = 1
    label = [o.label for o in scene.objects if "sit" in o.affordances][0]
    for start, match in [((torch.full((3, 3), float("nan")), good_rot), "NaN"),
                         ((torch.full((3, 3), 50.0), good_rot), "outside room"),
                         ((torch.zeros(3, 3), torch.zeros(3, 21, 6)), r"rot6d \(T, 22, 6\)"),
                         ((torch.zeros(1, 3), good_rot[:1]), "at least 2 frames"),
                         ("start", "at least 2 frames")]:
        with pytest.raises(ValueError, match=match):
            generate_long_term(scene, [("sit", label)], None, None, None, None, start)
    with pytest.raises(ValueError, match="seed must be between"):
        generate_long_term(scene, [("sit", label)], None, None, None, None, (torch.zeros(3, 3) + 1, good_rot), seed=-1)


# --- the Python API: each bad input a ValueError naming it ---------------------------------------
def _api_cases():
    from data_synth.scene import SceneConfig, generate_scene
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.conditioning import Conditions
    from purposer_lite.gpt import GPTConfig, PurposerGPT
    from purposer_lite.sampling import sample

    torch.manual_seed(0)
    gpt = PurposerGPT(GPTConfig.locomotion(n_layer=1, n_head=2, n_embd=32, point_width=16, groups=3, codes=11, steps=8))
    vq = MotionVQ(VQConfig(width=16, blocks=1, groups=3, codes=11, code_dim=4)).eval()

    def cond(B=2, N=16, **kw):
        c = dict(action=torch.zeros(B, dtype=torch.long), points=torch.zeros(B, N, 3),
                 point_labels=torch.zeros(B, N, dtype=torch.long), path=torch.zeros(B, 8, 2), goal=torch.zeros(B, 2))
        return Conditions(**{**c, **kw})
    from data_synth.actions import generate_clip
    from data_synth.navigation import OccupancyGrid
    from data_synth.scene import Scene
    from purposer_lite import metrics

    room = generate_scene(0, 0)
    empty_room = Scene(1, (4.0, 4.0), 2.5, [])
    relabelled = room.to_dict()
    relabelled["objects"][0]["label"] = "spaceship"
    nan3 = np.array([[np.nan, 0.0, 0.0]])
    return {
        "empty batch": (lambda: sample(gpt, cond(B=0)), "empty batch"),
        "no scene points": (lambda: sample(gpt, cond(N=0)), "at least one scene point"),
        "steps beyond the model": (lambda: sample(gpt, cond(), steps=100), "steps must be an integer in"),
        "negative steps": (lambda: sample(gpt, cond(), steps=-1), "steps must be"),
        "NaN temperature": (lambda: sample(gpt, cond(), temperature=float("nan")), "temperature"),
        "huge seed": (lambda: sample(gpt, cond(), seed=2**70), "seed must be between"),
        "goal 1e6 m away": (lambda: sample(gpt, cond(goal=torch.full((2, 2), 1e6))), "goal is 1000000.0 m"),
        "float labels": (lambda: sample(gpt, cond(action=torch.zeros(2))), "action must hold integer"),
        "a list for points": (lambda: sample(gpt, cond(points=[[0, 0, 0]])), "points must be a torch.Tensor"),
        "float observed": (lambda: sample(gpt, cond(), observed=torch.zeros(2, 1, 3)), "observed must hold integer"),
        "negative scene seed": (lambda: generate_scene(0, seed=-1), "seed must be between"),
        "string scene seed": (lambda: generate_scene(0, seed="a"), "seed must be an integer"),
        "negative scene id": (lambda: generate_scene(-2, seed=0), "scene_id"),
        "unknown required label": (lambda: generate_scene(0, 0, SceneConfig(require=("sofa",))), "require names an unknown"),
        "GPT n_head 0": (lambda: GPTConfig(n_head=0), "n_head"),
        "GPT n_layer 0": (lambda: GPTConfig(n_layer=0), "n_layer"),
        "VQ width 0": (lambda: VQConfig(width=0), "width"),
        "sdf of NaN": (lambda: room.sdf(nan3), "NaN"),
        "inside of NaN": (lambda: room.inside(nan3), "NaN"),
        "solid of NaN": (lambda: room.solid(nan3), "NaN"),
        "decode floats": (lambda: vq.decode(torch.zeros(1, 4, 3)), "integers"),
        "decode an empty batch": (lambda: vq.decode(torch.zeros(0, 4, 3, dtype=torch.long)), "B, T' >= 1"),
        "encode a root 1e30 m away": (lambda: vq.encode(torch.full((1, 4, 3), 1e30), rest_pose(1, 4)),
                                      "within 10000 m of the origin"),
        "path error of 0 steps": (lambda: metrics.path_error(torch.zeros(1, 0, 3), torch.zeros(1, 0, 2)),
                                  "at least one latent step"),
        "min_distance of an empty room": (lambda: metrics.min_distance(empty_room, torch.zeros(1, 5, 3)),
                                          "at least one object"),
        "min_distance to no object": (lambda: metrics.min_distance(room, torch.zeros(1, 5, 3), []), "at least one object"),
        "noncollision of no frames": (lambda: metrics.noncollision(room, torch.zeros(0, 5, 3)), "at least one frame"),
        "min_distance of no points": (lambda: metrics.min_distance(room, torch.zeros(2, 0, 3)), "one point"),
        "a clip of 8.5 frames": (lambda: generate_clip(room, OccupancyGrid(room), "idle", np.random.default_rng(0),
                                                       frames=8.5), "whole number of frames"),
        "an unknown furniture label": (lambda: Scene.from_dict(relabelled), "unknown label 'spaceship'"),
    }


def rest_pose(B, T):
    rot = torch.zeros(B, T, 22, 6)
    rot[..., 0] = rot[..., 4] = 1
    return rot


@pytest.mark.parametrize("case", list(_api_cases()))
def test_bad_api_input_is_a_clear_error(case):
    call, match = _api_cases()[case]
    with pytest.raises(ValueError, match=match):
        call()


def test_a_clip_needs_a_numpy_generator_and_a_dataset_names_its_splits(debug_dataset):
    from data_synth.actions import generate_clip
    from data_synth.navigation import OccupancyGrid
    from data_synth.scene import generate_scene

    room = generate_scene(0, 0)
    for rng, name in ((3, "int"), (None, "NoneType")):
        with pytest.raises(TypeError, match=f"rng must be a numpy Generator .*got {name}"):
            generate_clip(room, OccupancyGrid(room), "idle", rng, frames=8)
    with pytest.raises(KeyError, match="no split 'val' in this dataset; it has train, test"):
        debug_dataset.clip("val", 0)


def test_a_checkpoint_with_nan_weights_is_refused_on_write_and_on_read(tmp_path):
    model = torch.nn.Linear(3, 2)
    with torch.no_grad():
        model.weight[0, 0] = float("nan")
    with pytest.raises(CheckpointError, match="weight.*NaN or inf values.*diverged"):
        save_checkpoint(tmp_path / "m.pt", "vq", {}, model)
    assert not (tmp_path / "m.pt").exists()
    # one written some other way (an older version, a damaged cache) is refused when read
    from purposer_lite.checkpoint import FORMAT

    torch.save({"kind": "vq", "format": FORMAT, "config": {}, "meta": {},
                "state_dict": model.state_dict()}, tmp_path / "m.pt")
    with pytest.raises(CheckpointError, match="holds NaN or inf weights \\(weight\\)"):
        load_checkpoint(tmp_path / "m.pt", "vq")


def test_long_term_refuses_no_commands_and_a_start_inside_furniture(scene):
    from data_synth.stats import body_surface_from_motion
    from purposer_lite.long_term import CommandError, generate_long_term

    label = [o.label for o in scene.objects if "sit" in o.affordances][0]
    obj = scene.objects_with(label)[0]
    rot = rest_pose(1, 3)[0]
    root = torch.tensor([[obj.x, obj.y, 0.95]] * 3)            # standing in the middle of it
    assert float(scene.sdf(body_surface_from_motion(root, rot)).min()) < -0.05
    with pytest.raises(CommandError, match="commands is empty"):
        generate_long_term(scene, [], None, None, None, None, (root, rot))
    with pytest.raises(ValueError, match=f"the start motion ends inside .* #\\d+ of room {scene.id}"):
        generate_long_term(scene, [("sit", label)], None, None, None, None, (root, rot))


def test_float64_and_integer_coordinates_are_accepted():
    """What used to fail deep inside torch (Double vs Float) now works, with the same answer."""
    from purposer_lite.autoencoder import MotionVQ, VQConfig
    from purposer_lite.conditioning import Conditions
    from purposer_lite.gpt import GPTConfig, PurposerGPT
    from purposer_lite.sampling import sample

    torch.manual_seed(0)
    gpt = PurposerGPT(GPTConfig.locomotion(n_layer=1, n_head=2, n_embd=32, point_width=16, groups=3, codes=11, steps=8))
    pts = torch.rand(2, 16, 3, generator=torch.Generator().manual_seed(1))
    c = dict(action=torch.zeros(2, dtype=torch.long), point_labels=torch.zeros(2, 16, dtype=torch.long),
             path=torch.zeros(2, 8, 2), goal=torch.ones(2, 2))
    a = sample(gpt, Conditions(points=pts, **c), seed=3)
    b = sample(gpt, Conditions(points=pts.double(), **{**c, "goal": torch.ones(2, 2, dtype=torch.long)}), seed=3)
    assert torch.equal(a, b)
    vq = MotionVQ(VQConfig(width=16, blocks=1, groups=3, codes=11, code_dim=4)).eval()
    root, rot = torch.rand(1, 8, 3, dtype=torch.float64), torch.rand(1, 8, 22, 6, dtype=torch.float64)
    assert torch.equal(vq.encode(root, rot), vq.encode(root.float(), rot.float()))
