"""The offline HTML viewer in a real headless Chromium: no network, non-blank canvas, the slider moves the body."""
import os
import shutil

import numpy as np
import pytest
import torch

from data_synth.actions import generate_clip

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def need_browser():
    if not os.path.exists(CHROMIUM):
        if os.environ.get("CI"):
            pytest.fail("Chromium is missing in CI (.ci/run installs it from Debian's packages)")
        pytest.skip("Chromium is not installed (apt-get install chromium)")
    return pytest.importorskip("playwright.sync_api")


def test_three_js_comes_from_trimesh():
    from purposer_lite.export import three_js_source
    js = three_js_source()
    assert "TrackballControls" in js and "WebGLRenderer" in js and len(js) > 100_000


def test_html_viewer_offline(tmp_path, scene, grid):
    pw = need_browser()
    from purposer_lite.export import export_html

    clip = generate_clip(scene, grid, "walk", np.random.default_rng(0))
    page_path = export_html(tmp_path / "m.html", scene, torch.tensor(clip.root), torch.tensor(clip.rot6d),
                            paths=[clip.path], title="test walk")
    html = page_path.read_text()
    assert "http://" not in html.split("<script>")[0] and "<script src" not in html
    blocked = []
    with pw.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                    args=ARGS)   # playwright gives each launch a fresh, temporary profile
        page = browser.new_page(viewport={"width": 800, "height": 600})

        def route(r):
            if r.request.url.startswith("file://"):
                r.continue_()
            else:
                blocked.append(r.request.url)
                r.abort()

        page.route("**/*", route)
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(page_path.as_uri())
        page.wait_for_timeout(1500)
        assert not errors, errors
        shot0 = page.screenshot(path=str(tmp_path / "frame0.png"))
        canvas = page.evaluate("""() => { const c = document.querySelector('canvas');
            const g = document.createElement('canvas'); g.width = c.width; g.height = c.height;
            const x = g.getContext('2d'); x.drawImage(c, 0, 0);
            const d = x.getImageData(0, 0, g.width, g.height).data; const seen = new Set();
            for (let i = 0; i < d.length; i += 4 * 97) seen.add(d[i] + ',' + d[i+1] + ',' + d[i+2]);
            return seen.size; }""")
        assert canvas > 10, "the canvas is blank"
        page.fill("#frame", "60")
        page.dispatch_event("#frame", "input")
        page.wait_for_timeout(500)
        shot1 = page.screenshot(path=str(tmp_path / "frame60.png"))
        assert page.text_content("#label").startswith("60")
        browser.close()
    assert shot0 != shot1, "moving the slider did not change the picture"
    assert blocked == [], f"the page made network requests: {blocked}"
