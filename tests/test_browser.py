"""The notebooks' widgets in a real browser: JupyterLab serves a copy of the notebooks, headless
Chromium (driven by playwright) runs every cell from the menu, moves a slider and watches the
figure redraw.

nbval runs the notebooks' code but never renders a widget, so only a browser shows that a reader
who opens a notebook gets working sliders. Several minutes per run; run alone with
``pytest tests/test_browser.py``. Skips without the playwright package or a Chromium (the system's,
e.g. Debian's ``chromium``; this test never downloads one). The page's last view of each notebook
is saved as ``<notebook>.png`` in the test's temporary folder, beside ``jupyterlab.log``.
"""

import json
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
from types import SimpleNamespace

import pytest
from conftest import REPO_ROOT, need_extra

pytestmark = pytest.mark.slow  # a JupyterLab and a browser: minutes

need_extra("playwright.sync_api", "dev")  # the whole module skips without playwright

NOTEBOOKS = ["02_centroid_clustering.ipynb", "06_attention_visualization.ipynb"]
SERVER_START_S = 180  # JupyterLab's first start on two busy cores is slow
# A cold cache renders the data and trains the tiny model inside notebook 06: more than 10 minutes
# on two cores shared with another training job.
RUN_ALL_S = 1800
REDRAW_S = 120
CODE_PROMPTS = ".jp-Notebook .jp-CodeCell .jp-InputPrompt"
STDERR = '.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"]'


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def api(server, path: str, method: str = "GET"):
    """A call to the Jupyter server's REST API, answered as JSON (None when empty)."""
    request = urllib.request.Request(
        f"{server.url}/api/{path}", method=method, headers={"Authorization": f"token {server.token}"}
    )
    with urllib.request.urlopen(request, timeout=10) as response:
        body = response.read()
    return json.loads(body) if body else None


def served_copy(top: Path) -> Path:
    """``notebooks/`` copied to ``top/repo/notebooks`` with outputs cleared, so that every output
    the browser shows comes from this run and nothing in the repository is written to, and with
    collapsed inputs (the exercises' solutions) expanded, so that every cell's prompt shows its
    execution count.

    ``top/shared`` links to ``../shared`` beside the repository, where it exists, because the
    notebooks read ``../../shared/reference`` relative to their own folder.
    """
    served = top / "repo" / "notebooks"
    shutil.copytree(REPO_ROOT / "notebooks", served, ignore=shutil.ignore_patterns(".ipynb_checkpoints"))
    for path in served.glob("*.ipynb"):
        notebook = json.loads(path.read_text())
        for cell in notebook["cells"]:
            if cell["cell_type"] == "code":
                cell["outputs"], cell["execution_count"] = [], None
                cell["metadata"].get("jupyter", {}).pop("source_hidden", None)
        path.write_text(json.dumps(notebook, indent=1))
    shared = REPO_ROOT.parent / "shared"
    if shared.is_dir():
        (top / "shared").symlink_to(shared, target_is_directory=True)
    return served


def lab_settings(folder: Path) -> Path:
    """JupyterLab user settings for the test: every cell attached to the page (the default
    windowing may leave cells out of view unrendered) and no "fetch Jupyter news?" toast."""
    settings = {
        "notebook-extension/tracker": {"windowingMode": "none"},
        "apputils-extension/notification": {"fetchNews": "false", "checkForUpdates": False},
    }
    for name, values in settings.items():
        path = folder / "@jupyterlab" / f"{name}.jupyterlab-settings"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(values))
    return folder


def lab_config(folder: Path) -> Path:
    """A Jupyter config folder whose page config disables nbgrader's JupyterLab extension (the
    course extra installs it; a student's JupyterLab without nbgrader is what this test opens) and
    exposes the application as ``window.jupyterapp``, whose commands the test runs."""
    page_config = folder / "labconfig" / "page_config.json"
    page_config.parent.mkdir(parents=True, exist_ok=True)
    page_config.write_text(json.dumps({"disabledExtensions": {"@jupyter/nbgrader": True}, "exposeAppInBrowser": True}))
    return folder


def wait_for_server(server, process, log: Path):
    deadline = time.monotonic() + SERVER_START_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            pytest.fail(f"JupyterLab exited with {process.returncode}:\n{log.read_text()[-3000:]}")
        try:
            api(server, "status")
            return
        except OSError:
            time.sleep(1)
    pytest.fail(f"JupyterLab did not answer within {SERVER_START_S} s:\n{log.read_text()[-3000:]}")


def stop(process):
    """SIGTERM to JupyterLab's process group (it and its kernels), SIGKILL if that is ignored."""
    if process.poll() is not None:
        return
    os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=30)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """JupyterLab on a free local port, serving a copy of the notebooks; stopped however the
    tests end."""
    top = tmp_path_factory.mktemp("browser")
    served = served_copy(top)
    server = SimpleNamespace(port=free_port(), token=secrets.token_hex(16), root=served, top=top)
    server.url = f"http://127.0.0.1:{server.port}"
    env = {
        **os.environ,
        # the copy must use the cache the repository's notebooks use, and import this checkout's c2f
        "C2F_DATA_CACHE": os.environ.get("C2F_DATA_CACHE") or str(REPO_ROOT / "data" / "cache"),
        "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO_ROOT), os.environ.get("PYTHONPATH")])),
        # settings, workspaces and runtime files of this server only, not the user's
        "JUPYTERLAB_SETTINGS_DIR": str(lab_settings(top / "lab-settings")),
        "JUPYTERLAB_WORKSPACES_DIR": str(top / "lab-workspaces"),
        "JUPYTER_RUNTIME_DIR": str(top / "runtime"),
        # the reader's JupyterLab without the course's nbgrader extension (its menu and toolbar)
        "JUPYTER_CONFIG_DIR": str(lab_config(top / "jupyter-config")),
    }
    command = [sys.executable, "-m", "jupyter", "lab", "--no-browser", "--ServerApp.ip=127.0.0.1"]
    command += [f"--ServerApp.port={server.port}", "--ServerApp.port_retries=0"]
    command += [f"--IdentityProvider.token={server.token}", f"--ServerApp.root_dir={served}"]
    if os.geteuid() == 0:
        command.append("--allow-root")  # CI containers run as root; JupyterLab refuses that otherwise
    log = top / "jupyterlab.log"
    with log.open("w") as output:
        # a session of its own, so that stopping it reaches the kernels it starts
        process = subprocess.Popen(command, env=env, stdout=output, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for_server(server, process, log)
        yield server
    finally:
        stop(process)


def wait_for_kernel(server, name: str, timeout: float = SERVER_START_S):
    """Until the notebook's kernel has started and is idle (Run All is refused before)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        sessions = [s for s in api(server, "sessions") if s["path"].endswith(name)]
        if sessions and sessions[0]["kernel"]["execution_state"] == "idle":
            return sessions[0]["kernel"]["id"]
        time.sleep(1)
    pytest.fail(f"{name}: no idle kernel within {timeout} s")


def run_all_cells(page, server, name: str):
    """JupyterLab's Run All Cells command (the Run menu's item), then wait until no cell is queued or running
    (``[*]``) and the kernel is idle."""
    kernel = wait_for_kernel(server, name)
    # the command the menu's Run > Run All Cells runs (that menu item stopped answering playwright's
    # role locator once the course extra's packages were installed; the command is what it runs)
    page.wait_for_function("() => window.jupyterapp && window.jupyterapp.commands.isEnabled('notebook:run-all-cells')")
    page.evaluate("() => window.jupyterapp.commands.execute('notebook:run-all-cells')")
    # the outputs were cleared: a prompt other than "[ ]:" says the run has begun
    page.wait_for_function(
        f"() => [...document.querySelectorAll({CODE_PROMPTS!r})].some(p => /[*0-9]/.test(p.textContent))"
    )
    deadline = time.monotonic() + RUN_ALL_S
    while time.monotonic() < deadline:
        prompts = page.locator(CODE_PROMPTS).all_text_contents()
        if not any("*" in p for p in prompts) and api(server, f"kernels/{kernel}")["execution_state"] == "idle":
            return
        page.wait_for_timeout(2000)
    pytest.fail(f"{name}: cells still running after {RUN_ALL_S} s: {prompts}")


@pytest.fixture(scope="module", params=NOTEBOOKS, ids=[name.split(".")[0] for name in NOTEBOOKS])
def notebook(request, browser, server):
    """A page with one notebook open in JupyterLab, every cell run from a fresh kernel. (``browser``
    before ``server``: without a Chromium the test skips before JupyterLab starts.)"""
    name = request.param
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.set_default_timeout(60_000)
    # ?reset: a fresh workspace, not the previous page's, which would reopen the other notebook too
    page.goto(f"{server.url}/lab/tree/{name}?reset&token={server.token}")
    cells = json.loads((server.root / name).read_text())["cells"]
    page.locator(".jp-Notebook .jp-Cell").nth(len(cells) - 1).wait_for(state="attached", timeout=SERVER_START_S * 1000)
    try:
        run_all_cells(page, server, name)
        yield SimpleNamespace(page=page, name=name, code_cells=sum(c["cell_type"] == "code" for c in cells))
    finally:
        page.screenshot(path=server.top / f"{Path(name).stem}.png")  # what the page showed last, for a failure
        page.close()
        for kernel in api(server, "kernels"):  # the next notebook runs alone on the cores
            api(server, f"kernels/{kernel['id']}", method="DELETE")


def error_outputs(page) -> list[str]:
    """Texts of outputs that show a failure: tracebacks and errors on stderr, and widgets that
    could not be displayed."""
    shown = [t for t in page.locator(STDERR).all_text_contents() if "Traceback" in t or "Error" in t]
    shown += [t for t in page.locator(".jp-OutputArea-output").all_text_contents() if "Error displaying widget" in t]
    shown += page.locator(".jupyter-widgets-error-widget").all_text_contents()
    return shown


def test_every_cell_runs_top_to_bottom_without_an_error_output(notebook):
    prompts = [p.strip() for p in notebook.page.locator(CODE_PROMPTS).all_text_contents()]
    assert prompts == [f"[{n}]:" for n in range(1, notebook.code_cells + 1)], f"{notebook.name}: {prompts}"
    errors = error_outputs(notebook.page)
    assert not errors, f"{notebook.name}: " + "\n---\n".join(errors)


def test_widgets_render_and_a_slider_redraws_the_figure(notebook):
    """The widget cell shows its static figure (for a page without a kernel) above its controls;
    moving the slider redraws that figure in place (an IPython display handle)."""
    page = notebook.page
    slider_selector = ".jp-OutputArea .widget-slider"
    page.locator(slider_selector).first.wait_for(state="attached")  # widgets render after the kernel replies
    cell = page.locator(".jp-CodeCell", has=page.locator(slider_selector))
    assert cell.count() == 1, f"{notebook.name}: expected one cell with a slider, found {cell.count()}"
    slider = cell.locator(".widget-slider").first
    slider.scroll_into_view_if_needed()
    slider.wait_for(state="visible")
    figure = cell.locator(".jp-OutputArea-output img")
    figure.wait_for(state="visible")
    readout, before = slider.locator(".widget-readout"), figure.get_attribute("src")
    value = int(readout.inner_text())
    # the keyboard moves a noUiSlider handle one step, as a reader's arrow key does
    slider.locator(".noUi-handle").press("ArrowRight")
    figure_index = page.locator(".jp-CodeCell").evaluate_all(
        "(cells) => cells.findIndex(c => c.querySelector('.widget-slider'))"
    )
    page.wait_for_function(
        """([index, before]) => {
            const img = document.querySelectorAll('.jp-CodeCell')[index].querySelector('.jp-OutputArea-output img');
            return img && img.src !== before;
        }""",
        arg=[figure_index, before],
        timeout=REDRAW_S * 1000,
    )
    assert int(readout.inner_text()) == value + 1
    assert figure.count() == 1, f"{notebook.name}: {figure.count()} figures after the redraw"
    assert figure.get_attribute("src").startswith("data:image/png")
    errors = error_outputs(page)
    assert not errors, f"{notebook.name} after moving the slider: " + "\n---\n".join(errors)
