"""The MLflow UI shows gpsexp's runs, checked in a real headless Chromium over a real `mlflow ui`.

A tiny real launch (reach2d, LQR, 2 seeds x 2 iterations) through the CLI fills a SQLite store;
`mlflow ui` serves it on 127.0.0.1; Chromium (a fresh profile: empty localStorage, like a new
user's browser) is driven over the DevTools protocol and the rendered page text is polled
(``document.body.innerText``) until what we look for appears. Screenshots go to the test's tmp dir.

MLflow's UI bundle (20 MB of JS under mlflow/server/js/build) is handed to the browser from that
directory (the bytes the server would send for ``/static-files/...``): a starved ``mlflow ui`` at
nice 19 streams it for minutes. The page itself, every API call and every artifact come from the
server. Skips where no Chromium is installed.
"""
from __future__ import annotations

import base64
import itertools
import json
import mimetypes
import re
import shutil
import struct
import subprocess
import sys
import time
import urllib.request
import zlib
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from gpsexp import tracking
from tests.mlflow_server import clean_env as _env
from tests.mlflow_server import free_port, wait_healthy
from tests.mlflow_server import stop_server as _stop

CHROMIUM = next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium installed (chromium, chromium-browser "
                                "or google-chrome on PATH): the MLflow UI cannot be checked in a browser")

WAIT_S = 600  # generous: a loaded CI machine; nothing here is a timed assert


def _png(w: int, h: int) -> bytes:
    """A w x h RGB gradient as PNG bytes (the stand-in report figure)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    rows = b"".join(b"\0" + bytes(v for x in range(w) for v in (255 * x // w, 255 * y // h, 160)) for y in range(h))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


def _png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n", data[:8]
    return struct.unpack(">II", data[16:24])


class Browser:
    """Headless Chromium driven over the DevTools protocol (one page, synchronous websocket)."""

    def __init__(self, profile: Path, static_dir: Path | None, size=(1600, 1000)):
        profile.mkdir(parents=True, exist_ok=True)
        self.static_dir = static_dir
        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
             "--no-first-run", "--no-default-browser-check", f"--user-data-dir={profile}",
             "--remote-debugging-port=0", f"--window-size={size[0]},{size[1]}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        from websockets.sync.client import connect

        port_file, t_end = profile / "DevToolsActivePort", time.time() + WAIT_S
        while not (port_file.exists() and port_file.read_text().strip()):
            if self.proc.poll() is not None or time.time() > t_end:
                _stop(self.proc)
                pytest.fail("Chromium did not start (no DevToolsActivePort)")
            time.sleep(0.2)
        port = int(port_file.read_text().split()[0])
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=30) as r:
                    pages = [t for t in json.load(r) if t["type"] == "page"]
                if pages:
                    break
            except OSError:
                pass
            time.sleep(0.2)
        # entered as a context manager (websockets 17 deprecates a bare connect(); older versions
        # return the same connection from __enter__), left in close()
        self._connection = connect(pages[0]["webSocketDebuggerUrl"], max_size=None, open_timeout=WAIT_S)
        self.ws = self._connection.__enter__()
        self.ids = itertools.count(1)
        self.send("Page.enable")
        self.send("Runtime.enable")
        if static_dir is not None:
            self.send("Fetch.enable", {"patterns": [{"urlPattern": "*/static-files/*", "requestStage": "Request"}]})

    # -- protocol
    def _post(self, method, params):
        i = next(self.ids)
        self.ws.send(json.dumps({"id": i, "method": method, "params": params}))
        return i

    def _event(self, msg):
        if msg.get("method") != "Fetch.requestPaused":
            return
        p = msg["params"]
        rel = p["request"]["url"].split("#")[0].split("?")[0].split("/static-files/", 1)[1]
        f = (self.static_dir / rel).resolve()
        if self.static_dir.resolve() in f.parents and f.is_file():
            ctype = mimetypes.guess_type(f.name)[0] or "application/octet-stream"
            self._post("Fetch.fulfillRequest", {"requestId": p["requestId"], "responseCode": 200,
                                                "responseHeaders": [{"name": "Content-Type", "value": ctype}],
                                                "body": base64.b64encode(f.read_bytes()).decode()})
        else:
            self._post("Fetch.continueRequest", {"requestId": p["requestId"]})

    def send(self, method, params=None):
        i = self._post(method, params or {})
        t_end = time.time() + WAIT_S
        while True:
            msg = json.loads(self.ws.recv(timeout=max(0.1, t_end - time.time())))
            if msg.get("id") == i:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self._event(msg)

    def pump(self, seconds):
        """Serve the browser's requests for `seconds` (instead of sleeping)."""
        t_end = time.time() + seconds
        while (left := t_end - time.time()) > 0:
            try:
                msg = json.loads(self.ws.recv(timeout=left))
            except TimeoutError:
                return
            self._event(msg)

    # -- page
    def js(self, expr):
        r = self.send("Runtime.evaluate", {"expression": expr, "returnByValue": True, "awaitPromise": True})
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expr[:80]}: {r['exceptionDetails'].get('exception', r['exceptionDetails'])}")
        return r["result"].get("value")

    def goto(self, url):
        """Load url afresh (a hash-only change would keep the single-page app's state)."""
        self.send("Page.navigate", {"url": "about:blank"})
        self.send("Page.navigate", {"url": url})

    def text(self) -> str:
        return self.js("document.body ? document.body.innerText : ''") or ""

    def wait(self, pred, what: str, shot: Path | None = None) -> str:
        """Poll the page text until pred(text) holds; fail (with a screenshot) after WAIT_S."""
        t_end = time.time() + WAIT_S
        while True:
            t = self.text()
            if pred(t):
                return t
            if time.time() > t_end:
                if shot is not None:
                    self.screenshot(shot)
                pytest.fail(f"the MLflow UI never showed {what} at {self.js('location.href')}; "
                            f"page text: {' | '.join(t.split())[:1500]}")
            self.pump(1.0)

    def click(self, js_element: str) -> None:
        assert self.js(f"(() => {{ const e = {js_element}; if (!e) return false; e.click(); return true; }})()"), js_element

    def screenshot(self, path: Path) -> None:
        path.write_bytes(base64.b64decode(self.send("Page.captureScreenshot", {"format": "png"})["data"]))

    def close(self):
        try:
            self._connection.__exit__(None, None, None)
        finally:
            _stop(self.proc)


# ---------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A store with one real launch (parent + 2 seed runs) and a run named report with a PNG."""
    root = tmp_path_factory.mktemp("ui")
    p = subprocess.run([sys.executable, "-m", "gpsexp.cli", "task=reach2d", "algo=lqr", "prior=none", "samples=3",
                        "seeds=2", "iterations=2", "video_every=2", "video_stride=5", f"output_root={root}"],
                       capture_output=True, text=True, env=_env(), timeout=1800)
    assert p.returncode == 0, p.stderr[-3000:]
    uri = f"sqlite:///{root / 'mlflow.db'}"
    c = MlflowClient(uri)
    exp_id = c.get_experiment_by_name("gpsexp").experiment_id
    runs = c.search_runs([exp_id])
    parent = next(r for r in runs if r.data.tags.get("gpsexp.role") == "parent")
    seeds = {r.data.tags["seed"]: r for r in runs if r.data.tags.get("gpsexp.role") == "seed"}
    report = next((r for r in runs if r.info.run_name == "report"), None)
    png = None
    if report is not None:  # the report's own run, if the launch logged one
        stack = [None]
        while stack and png is None:
            for a in c.list_artifacts(report.info.run_id, stack.pop()):
                if a.is_dir:
                    stack.append(a.path)
                elif a.path.endswith(".png"):
                    png = a.path
                    break
    if png is None:  # a stand-in: a run named report with one figure
        report = c.create_run(exp_id, run_name="report", tags={"gpsexp.role": "report"})
        tracking.RunLog(uri, report.info.run_id, c).bytes(_png(96, 64), "figures/standin.png")
        c.set_terminated(report.info.run_id)
        png = "figures/standin.png"
    png_size = _png_size(tracking.RunLog(uri, report.info.run_id, c).download(png))
    return dict(root=root, uri=uri, exp_id=exp_id, parent=parent, seeds=seeds, report=report, png=png,
                png_size=png_size)


@pytest.fixture(scope="module")
def ui(store):
    """`mlflow ui` over the store (the command gpsexp prints), on a free port."""
    port = free_port()
    cmd = tracking.ui_command(store["uri"], store["exp_id"]).split(",")[0].split()
    assert cmd[:2] == ["mlflow", "ui"], cmd
    proc = subprocess.Popen([sys.executable, "-m", "mlflow", *cmd[1:], "--host", "127.0.0.1", "--port", str(port),
                             "--workers", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True, env=_env(MLFLOW_SERVER_ENABLE_JOB_EXECUTION="false"))
    base = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(base, proc, WAIT_S, "mlflow ui")
        yield base
    finally:
        _stop(proc)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    import mlflow

    static = Path(mlflow.__file__).parent / "server" / "js" / "build"
    b = Browser(tmp_path_factory.mktemp("chromium-profile"), static if static.is_dir() else None)
    try:
        yield b
    finally:
        b.close()


def _wait_for_image(browser, w, h, name, failed_shot):
    """Until the page shows an <img> of the artifact's bytes (a blob from get-artifact) at w x h."""
    shown = ("[...document.querySelectorAll('img')].filter(i => i.src.startsWith('blob:') && i.complete && "
             f"i.naturalWidth == {w} && i.naturalHeight == {h} && i.offsetWidth > 0).length")
    t_end = time.time() + WAIT_S
    while not browser.js(shown):
        if time.time() > t_end:
            browser.screenshot(failed_shot)
            pytest.fail(f"no {w}x{h} image shown for {name} at {browser.js('location.href')}")
        browser.pump(1.0)


def _run_page(ui, store, run, tab):
    return f"{ui}/#/experiments/{store['exp_id']}/runs/{run.info.run_id}/{tab}?workflowType=machine_learning"


# ---------------------------------------------------------------- tests (in order: one browser)
def test_printed_page_opens_the_runs_table_with_nested_seed_runs(store, ui, browser):
    """A fresh browser opening the page gpsexp prints lands on the experiment's runs table (not
    the GenAI overview), lists the parent run, and shows the seed runs nested under it."""
    shots = store["root"]
    url = tracking.ui_url(ui, store["exp_id"])
    printed = tracking.ui_command(store["uri"], store["exp_id"])
    assert printed.endswith(tracking.ui_url(tracking.UI_DEFAULT, store["exp_id"]))
    browser.goto(url)
    parent = store["parent"].info.run_name
    text = browser.wait(lambda t: parent in t and re.search(r"\b[1-9]\d* matching runs", t),
                        "the runs table with the parent run", shots / "ui_landing_failed.png")
    browser.screenshot(shots / "ui_landing.png")
    href = browser.js("location.href")
    assert f"/experiments/{store['exp_id']}/runs" in href and "workflowType=machine_learning" in href, href
    assert "Send your first trace" not in text and "Model training" in text
    if "seed0" not in text:  # nested runs start collapsed: expand the parent (toggle in its Run Name cell)
        browser.click(f"document.querySelector('[row-id=\"{store['parent'].info.run_id}\"] "
                      f"[data-component-id*=\"runnamecellrenderer\"]')")
    browser.wait(lambda t: "seed0" in t and "seed1" in t, "the seed runs under the parent",
                 shots / "ui_expand_failed.png")
    browser.screenshot(shots / "ui_runs_expanded.png")
    # the seed rows are children of the parent row: listed right after it
    order = browser.js("[...document.querySelectorAll('.ag-pinned-left-cols-container [row-id]')]"
                       ".sort((a, b) => +a.getAttribute('row-index') - +b.getAttribute('row-index'))"
                       ".map(e => e.getAttribute('row-id'))")
    seeds = {s: r.info.run_id for s, r in store["seeds"].items()}
    i = order.index(store["parent"].info.run_id)
    assert set(order[i + 1:i + 3]) == set(seeds.values()), (order, seeds)


def test_seed_run_charts_the_task_metric_at_top_level(store, ui, browser):
    """A seed run's Model metrics tab charts target_distance as a top-level metric: in the section
    of unprefixed metrics (not diag/ or time/), its legend naming the bare key."""
    shots, run = store["root"], store["seeds"]["0"]
    browser.goto(_run_page(ui, store, run, "model-metrics"))
    browser.wait(lambda t: "Model metrics" in t and re.search(r"\bdiag\s*\(\d+\)", t), "the metric chart sections")
    browser.js("document.querySelector('input[placeholder*=\"Search metric charts\"]').focus()")
    browser.send("Input.insertText", {"text": "target_distance"})
    legend = f"{run.info.run_name} (target_distance)"
    text = browser.wait(lambda t: legend in t, f"a chart with legend {legend!r}", shots / "ui_metrics_failed.png")
    browser.pump(3)  # let the plot draw for the screenshot
    browser.screenshot(shots / "ui_seed_metrics.png")
    assert "diag/target_distance" not in text and "time/target_distance" not in text
    # the matching charts sit only in the section of unprefixed metrics, not under diag or time
    sections = [name for name, _ in re.findall(r"^(\S[^\n]*)\n\((\d+)\)$", text, flags=re.M)]
    assert sections == ["Model metrics"], sections
    # and the plot is drawn (Plotly SVG with a line) in that chart
    assert browser.js("document.querySelectorAll('.js-plotly-plot path.js-line, .js-plotly-plot .scatterlayer path').length") > 0


def test_artifacts_are_listed_and_an_image_is_shown(store, ui, browser):
    """The parent's artifacts list config.yaml and curves.csv (so do the seeds'); a figure of the
    report run opens as an image."""
    shots = store["root"]
    for name, run in (("parent", store["parent"]), ("seed0", store["seeds"]["0"])):
        browser.goto(_run_page(ui, store, run, "artifacts"))
        browser.wait(lambda t: "config.yaml" in t and "curves.csv" in t, f"config.yaml and curves.csv of the {name}",
                     shots / f"ui_artifacts_{name}_failed.png")
    browser.screenshot(shots / "ui_artifacts_seed.png")
    # curves.csv opens as a preview of its table (header: iteration, ..., target_distance)
    browser.goto(_run_page(ui, store, store["seeds"]["0"], "artifacts/curves.csv"))
    browser.wait(lambda t: re.search(r"\biteration\b", t) and "target_distance" in t, "the preview of curves.csv",
                 shots / "ui_curves_failed.png")
    browser.screenshot(shots / "ui_curves_csv.png")
    report, png = store["report"], store["png"]
    browser.goto(_run_page(ui, store, report, f"artifacts/{png}"))
    browser.wait(lambda t: png.rsplit("/", 1)[-1] in t, f"the report's {png}")
    # the preview is an <img> of the artifact's bytes (a blob from get-artifact), at the PNG's size
    w, h = store["png_size"]
    _wait_for_image(browser, w, h, png, shots / "ui_report_failed.png")
    browser.screenshot(shots / "ui_report_figure.png")


def test_a_rollout_animation_is_listed_and_plays(store, ui, browser):
    """The seed's animations/<condition>/iter_XXXX.gif (video_every) is listed among its artifacts
    and opens in the artifact view as an image of the GIF's size."""
    c = MlflowClient(store["uri"])
    seed = store["seeds"]["0"]
    gifs = [a.path for d in c.list_artifacts(seed.info.run_id, "animations") for a in c.list_artifacts(seed.info.run_id, d.path)]
    if not gifs:
        pytest.skip("offscreen rendering unavailable: the launch logged no animation")
    gif = gifs[0]
    data = tracking.RunLog(store["uri"], seed.info.run_id, c).download(gif)
    assert data[:6] in (b"GIF87a", b"GIF89a")
    w, h = struct.unpack("<HH", data[6:10])
    shots = store["root"]
    browser.goto(_run_page(ui, store, seed, f"artifacts/{gif}"))
    browser.wait(lambda t: gif.rsplit("/", 1)[-1] in t, f"the seed's {gif}", shots / "ui_gif_listed_failed.png")
    _wait_for_image(browser, w, h, gif, shots / "ui_gif_failed.png")
    browser.screenshot(shots / "ui_animation.png")
