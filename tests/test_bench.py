import json
import subprocess
import sys


def run(*args):
    return subprocess.run([sys.executable, "-m", "purposer_lite.bench", *args], capture_output=True, text=True, timeout=300)


def test_sample_bench_json():
    r = run("sample", "--json", "--k", "4", "--repeats", "1")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for key in ("sample_seconds_cached", "sample_seconds_nocache", "speedup"):
        assert out[key] > 0


def test_bench_bad_input(tmp_path):
    for args, msg in [(("vq", "--data", str(tmp_path / "nope"), "--json"), "no dataset directory"),
                      (("gpt", "--data", str(tmp_path), "--json"), "no manifest.json"),
                      (("vq", "--data", str(tmp_path), "--steps", "0"), "argument --steps: must be a positive integer, got 0"),
                      (("sample", "--k", "0"), "argument --k: must be a positive integer, got 0")]:
        r = run(*args)
        assert r.returncode != 0 and msg in r.stderr and "Traceback" not in r.stderr
