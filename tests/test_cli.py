import json
import subprocess
import sys


def run(*args):
    return subprocess.run([sys.executable, "-m", "data_synth", *args], capture_output=True, text=True, timeout=300)


def test_build_and_stats_json(tmp_path):
    out = tmp_path / "d"
    r = run("build", "--out", str(out), "--preset", "debug", "--seed", "0", "--workers", "1")
    assert r.returncode == 0, r.stderr
    assert "50 clips" in r.stdout
    r2 = run("build", "--out", str(out), "--preset", "debug", "--seed", "0")
    assert "reused" in r2.stdout
    s = run("stats", str(out), "--json")
    assert s.returncode == 0, s.stderr
    stats = json.loads(s.stdout)
    for key in ("clips", "train_scenes", "test_scenes", "clips_per_action", "gt_noncollision", "gt_contact_002",
                "foot_skate", "build_seconds"):
        assert key in stats
    assert stats["clips"] == 50


def test_bad_input_exits_nonzero_without_traceback(tmp_path):
    cases = [
        (("build", "--out", str(tmp_path / "x"), "--preset", "huge"), "invalid choice: 'huge'"),
        (("build", "--out", str(tmp_path / "x"), "--seed", "-1"), "argument --seed: must be between 0 and 4294967295, got -1"),
        (("stats", str(tmp_path / "missing"), "--json"), "no dataset directory"),
        (("stats", str(tmp_path), "--json"), "no manifest.json"),
        (("explode",), "invalid choice"),
    ]
    for args, msg in cases:
        r = run(*args)
        assert r.returncode != 0
        assert msg in r.stderr
        assert "Traceback" not in r.stderr
    f = tmp_path / "afile"
    f.write_text("x")
    r = run("build", "--out", str(f), "--preset", "debug")
    assert r.returncode != 0 and "Traceback" not in r.stderr and "not a directory" in r.stderr


def test_one_command_line_runs_every_stage(tmp_path, capsys):
    """``python -m purposer_lite COMMAND`` reaches each stage's command line, with its own name in the help, and
    refuses an unknown command; the module entry points (``python -m purposer_lite.bench``) still work."""
    import pytest

    from purposer_lite.__main__ import COMMANDS, main

    assert set(COMMANDS) == {"train", "bench", "table", "mocap"}
    for name in COMMANDS:
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0 and f"usage: python -m purposer_lite {name}" in capsys.readouterr().out
    assert main(["train", "vq", "--data", str(tmp_path / "missing")]) == 1
    assert "no dataset directory" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["frobnicate"])
    assert e.value.code == 2 and "invalid choice: 'frobnicate'" in capsys.readouterr().err
    r = subprocess.run([sys.executable, "-m", "purposer_lite.bench", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "usage: python -m purposer_lite.bench" in r.stdout
