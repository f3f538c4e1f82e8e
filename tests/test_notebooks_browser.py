"""Notebooks 02 and 05 in a real JupyterLab, driven through its UI by headless Chromium.

A JupyterLab server is started on 127.0.0.1 (random free port, random token) over a copy of
the notebooks, so nothing is written back to the repository; the page runs every cell from
the Run menu, then the test checks that the pythreejs canvas is not blank and that moving
the frame slider changes it. Every request to a host other than 127.0.0.1 is blocked.
Screenshots go to ``test-artifacts/browser/``. Runs after the nbval pass (see ``conftest.py``),
so the models those notebooks train are already in the cache.
"""
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from test_export_browser import ARGS, CHROMIUM, need_browser

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "test-artifacts" / "browser"
pytestmark = pytest.mark.browser


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def lab(tmp_path_factory):         # one server per notebook: no workspace shared between the two
    need_browser()
    root = tmp_path_factory.mktemp("lab")
    for nb in ("02_synthetic_motion.ipynb", "05_conditioning_in_context.ipynb"):
        shutil.copy(ROOT / "notebooks" / nb, root / nb)
    port, token = free_port(), secrets.token_hex(16)
    settings = root / ".settings"
    # every cell stays in the page (no windowing), and no news pop-up over the notebook
    for ext, name, value in [("notebook-extension", "tracker", '{"windowingMode": "none"}'),
                             ("apputils-extension", "notification", '{"fetchNews": "false"}')]:
        (settings / "@jupyterlab" / ext).mkdir(parents=True, exist_ok=True)
        (settings / "@jupyterlab" / ext / f"{name}.jupyterlab-settings").write_text(value)
    env = dict(os.environ, JUPYTER_CONFIG_DIR=str(root / ".jupyter"), JUPYTER_RUNTIME_DIR=str(root / ".runtime"),
               JUPYTERLAB_SETTINGS_DIR=str(settings), JUPYTERLAB_WORKSPACES_DIR=str(root / ".workspaces"),
               MPLBACKEND="module://matplotlib_inline.backend_inline")
    log = open(root / "lab.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "jupyter", "lab", "--no-browser", "--ServerApp.ip=127.0.0.1",
                             f"--ServerApp.port={port}", "--ServerApp.port_retries=0",
                             f"--IdentityProvider.token={token}", f"--ServerApp.root_dir={root}",
                             "--LabApp.news_url=", "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate",
                             *(["--allow-root"] if os.geteuid() == 0 else [])],
                            stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(120):
            try:
                urllib.request.urlopen(f"{base}/api/status?token={token}", timeout=2)
                break
            except OSError:
                if proc.poll() is not None:
                    pytest.fail(f"JupyterLab exited: {(root / 'lab.log').read_text()[-2000:]}")
                time.sleep(0.5)
        else:
            pytest.fail("JupyterLab did not start in 60 s")
        yield base, token
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)          # the server and its kernels, by the PID we started
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        log.close()


CANVAS_STATS = """(c) => { const g = document.createElement('canvas'); g.width = c.width; g.height = c.height;
    const x = g.getContext('2d'); x.drawImage(c, 0, 0);
    const d = x.getImageData(0, 0, g.width, g.height).data; const seen = new Set(); let sum = 0;
    for (let i = 0; i < d.length; i += 4 * 31) { seen.add(d[i] + ',' + d[i+1] + ',' + d[i+2]); sum += d[i] * (i % 997); }
    return [seen.size, sum]; }"""


def run_notebook_in_lab(pw, base, token, name, tmp, timeout_s):
    blocked = []
    with pw.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(str(tmp / f"profile-{name}"), executable_path=CHROMIUM,
                                                   headless=True, args=ARGS, viewport={"width": 1400, "height": 1000})

        def route(r):
            host = r.request.url.split("://", 1)[-1].split("/", 1)[0].split(":")[0]
            if r.request.url.startswith(("data:", "blob:")) or host == "127.0.0.1":
                r.continue_()
            else:
                blocked.append(r.request.url)
                r.abort()

        ctx.route("**/*", route)
        page = ctx.new_page()
        page.goto(f"{base}/lab/tree/{name}?token={token}")
        page.wait_for_selector(".jp-NotebookPanel .jp-Cell", timeout=90_000)
        page.locator(".jp-NotebookPanel .jp-Cell").first.click()          # focus the notebook
        page.wait_for_selector(".jp-Notebook-ExecutionIndicator[data-status='idle']", timeout=90_000)
        page.wait_for_timeout(2000)
        dialog = page.locator(".jp-Dialog button.jp-mod-accept")      # "Select Kernel", if JupyterLab asks
        if dialog.count():
            dialog.first.click()
            page.wait_for_selector(".jp-Notebook-ExecutionIndicator[data-status='idle']", timeout=90_000)
        # Run > Run All Cells, through the menu bar like a user
        page.get_by_role("menuitem", name="Run", exact=True).click(timeout=30_000)
        # by its label: JupyterLab 4.7 gives this entry role "menuitemcheckbox", 4.6 gave "menuitem"
        page.locator("li.lm-Menu-item:has(> .lm-Menu-itemLabel:text-is('Run All Cells'))").click(timeout=30_000)
        t0 = time.time()
        page.wait_for_timeout(3000)
        while True:
            # done when every code cell shows an execution count: no [*] (running) and no [ ] (not run)
            busy = page.evaluate("""() => [...document.querySelectorAll('.jp-CodeCell .jp-InputPrompt')]
                                         .some(e => /\\[[ *]?\\]/.test(e.textContent))""")
            idle = page.locator(".jp-Notebook-ExecutionIndicator[data-status='idle']").count() > 0
            if not busy and idle:
                break
            if time.time() - t0 > timeout_s:
                page.screenshot(path=str(ARTIFACTS / f"{name}-timeout.png"), full_page=True)
                pytest.fail(f"{name} still running after {timeout_s} s")
            page.wait_for_timeout(2000)
        seconds = time.time() - t0
        errors = page.evaluate("""() => [...document.querySelectorAll(
                '[data-mime-type="application/vnd.jupyter.error"], [data-mime-type="application/vnd.jupyter.stderr"]')]
            .map(e => e.textContent).filter(t => /Error|Traceback/.test(t))""")
        if errors:
            page.screenshot(path=str(ARTIFACTS / f"{name}-error.png"), full_page=True)
        assert not errors, f"{name}: a cell raised: {errors[0][:1500]}"
        canvas = page.locator(".jp-OutputArea-output canvas >> visible=true").first
        try:
            canvas.wait_for(timeout=60_000)
        except Exception:
            page.screenshot(path=str(ARTIFACTS / f"{name}-no-canvas.png"), full_page=True)
            raise
        canvas.scroll_into_view_if_needed()
        page.wait_for_timeout(1500)
        before = canvas.evaluate(CANVAS_STATS)
        shot0 = canvas.screenshot(path=str(ARTIFACTS / f"{name}-frame0.png"))
        assert before[0] > 20, f"{name}: the 3D canvas is blank ({before[0]} colours)"
        # the frame slider of the same viewer: press End on its handle (noUiSlider keyboard control)
        viewer = canvas.locator("xpath=ancestor::div[contains(@class, 'widget-vbox')][1]")
        handle = viewer.locator(".widget-slider .noUi-handle").first
        handle.focus()
        handle.press("End")
        page.wait_for_timeout(2500)
        after = canvas.evaluate(CANVAS_STATS)
        shot1 = canvas.screenshot(path=str(ARTIFACTS / f"{name}-last-frame.png"))
        page.screenshot(path=str(ARTIFACTS / f"{name}-page.png"))
        ctx.close()
    assert shot0 != shot1 and before != after, f"{name}: moving the frame slider did not change the picture"
    assert blocked == [], f"{name}: requests to other hosts: {blocked[:5]}"
    return seconds


@pytest.mark.parametrize("name,timeout_s", [("02_synthetic_motion.ipynb", 300), ("05_conditioning_in_context.ipynb", 600)])
def test_notebook_in_jupyterlab(lab, name, timeout_s, tmp_path):
    pw = need_browser()
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    base, token = lab
    seconds = run_notebook_in_lab(pw, base, token, name, tmp_path, timeout_s)
    print(f"{name}: all cells ran in JupyterLab in {seconds:.0f} s")
