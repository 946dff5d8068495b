"""`stmcl view RUN`: one self-contained page, checked as a file and in a real browser (headless Chromium
driven by Selenium: Debian's chromium and chromium-driver, which .ci/run installs). Screenshots go to
test-artifacts/view/ in the checkout for a person to look at."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import run_ok, stmcl

ROOT = Path(__file__).resolve().parents[1]
SHOTS = ROOT / "test-artifacts" / "view"
CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")


def page(run, tmp_path, *extra) -> Path:
    out = tmp_path / "view.html"
    run_ok("view", run, "-o", out, *extra)
    return out


def test_page_is_self_contained(example_run, tmp_path):
    """Script, style and data inline: nothing fetched (no src/href to anything but inline data), one file,
    written with the umask's permissions, and the summary says what it holds."""
    walk = tmp_path / "walk.bvh"
    run_ok("synth", example_run, "--walk", "5", "-o", walk)
    out = tmp_path / "v.html"
    p = run_ok("view", example_run, "-o", out, "--motion", walk, "--json")
    s = json.loads(p.stdout)
    html = out.read_text(encoding="utf-8")
    assert s["output"] == str(out) and s["bytes"] == len(html.encode()) and s["motions"] == ["walk.bvh"]
    assert s["overview"] and s["edges"] > 0 and s["hubs"] > 0
    refs = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)""", html)
    assert all(r.startswith("data:") for r in refs), refs
    assert "<script src" not in html and "<link" not in html and "@import" not in html
    assert not re.search(r"\bfetch\(|XMLHttpRequest|new WebSocket", html)
    assert oct(out.stat().st_mode & 0o777) == oct(0o666 & ~_umask())
    blob = json.loads(re.search(r'<script type="application/json" id="stmcl-data">(.*?)</script>', html, re.S)
                      .group(1).replace("<\\/", "</"))
    data = blob["data"]
    assert len(data["edges"]) == s["edges"] and data["shapes"]["positions"][0] == sum(e["frames"] for e in data["edges"])
    assert s["bytes"] < 2e6  # compact: quantized joint positions, deflated


def test_packed_positions_round_trip():
    """pack_positions → unpack_positions (what the page does) within half a step, on seeded random motion:
    segments of every length (1 row, many), values near the bound, and an empty array; too far is an error."""
    import base64
    import importlib
    import zlib

    from stmcl.stages.view import ViewError, pack_positions, unpack_positions

    view = importlib.import_module("stmcl.stages.view")

    rng = np.random.default_rng(7)
    walk = np.cumsum(rng.normal(0, 3.0, size=(500, 22, 3)), axis=0) + 1e4
    for a, starts, step in [(walk, [0, 1, 2, 40, 41, 499], 0.05), (walk, [0], 0.05),
                            (rng.uniform(-1, 1, (9, 2, 3)) * 0.99 * 2**30, [0, 4], 1.0),
                            (np.zeros((0, 22, 3)), [], 0.1), (rng.normal(size=(3, 1, 3)), [0, 1, 2], 1e-3)]:
        packed = pack_positions(a, starts, step)
        back = unpack_positions(packed, starts, step, a.shape)
        assert back.shape == a.shape and (a.size == 0 or np.abs(back - a).max() <= 0.5 * step + 1e-9 * np.abs(a).max())
        for rows in (1, 7):  # packed a few rows at a time (a library's page): the same varints
            with pytest.MonkeyPatch.context() as patch:
                patch.setattr(view, "PACK_ROWS", rows)
                assert zlib.decompress(base64.b64decode(pack_positions(a, starts, step))) == \
                    zlib.decompress(base64.b64decode(packed))
    with pytest.raises(ViewError, match="too far"):
        pack_positions(np.full((2, 1, 3), 2.0**31), [0], 1.0)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def test_bad_input(example_run, graph_only_run, tmp_path):
    """Exit 2 with a message, and no page: a run not snapped, a missing folder, a missing or broken motion."""
    for args, needle in [((graph_only_run,), "not snapped"),
                         ((example_run, "-o", tmp_path / "no" / "v.html"), "does not exist"),
                         ((example_run, "--motion", tmp_path / "absent.bvh"), "cannot read"),
                         ((example_run, "--motion", _write(tmp_path / "bad.bvh", "HIERARCHY\nnonsense\n")), "bad.bvh")]:
        p = stmcl("view", *args, "-o", tmp_path / "v.html") if "-o" not in args else stmcl("view", *args)
        assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr, (args, p.stderr)
    assert not (tmp_path / "v.html").exists() and not list(tmp_path.glob(".tmp-*"))


def _write(path, text):
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def graph_only_run(example_run, tmp_path_factory):
    run = tmp_path_factory.mktemp("unsnapped") / "RUN"
    shutil.copytree(example_run, run)
    run_ok("-q", "graph", run, "--force")  # a fresh graph.json: no snap section (and no clips)
    return run


# --- in a real browser ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def browser():
    missing = [n for n, p in (("chromium", CHROMIUM), ("chromedriver", DRIVER)) if not p]
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.options import Options
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        missing.append("selenium (pip install -e .[test])")
    if missing:
        why = f"{', '.join(missing)} not installed (Debian: apt-get install chromium chromium-driver)"
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the browser tests: {why}")
        pytest.skip(why)
    opts = Options()
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1400,900"):
        opts.add_argument(a)
    opts.binary_location = CHROMIUM
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(DRIVER), options=opts)
    driver.set_page_load_timeout(60)
    yield driver
    driver.quit()


def _open(browser, path):
    browser.get(path.as_uri())
    for _ in range(100):
        if browser.execute_script("return !!(window.stmclViewer && window.stmclViewer.ready)"):
            return
        time.sleep(0.1)
    raise AssertionError(f"the page never became ready; console: {browser.get_log('browser')}")


def _canvas_pixels(browser) -> np.ndarray:
    """The 3-D view's pixels (RGB) from the browser's own screenshot of the canvas element."""
    import io

    from PIL import Image

    el = browser.find_element("id", "view")
    return np.asarray(Image.open(io.BytesIO(el.screenshot_as_png)).convert("RGB"), dtype=np.float64)


def _shot(browser, name):
    SHOTS.mkdir(parents=True, exist_ok=True)
    browser.save_screenshot(str(SHOTS / f"{name}.png"))


def _errors(browser):
    return [e for e in browser.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]


def _steer_and_watch(browser, turn=120.0, seconds=10.0):
    """Steer ``turn`` degrees away from the current heading; the heading error over ``seconds`` of wall time."""
    s0 = browser.execute_script("return window.stmclViewer.state()")
    target = s0["heading"] + turn
    browser.execute_script("window.stmclViewer.steer(arguments[0])", target)
    errors, t_start = [], time.time()
    while time.time() - t_start < seconds:
        s = browser.execute_script("return window.stmclViewer.state()")
        errors.append((s["time"], abs((s["heading"] - target + 180) % 360 - 180)))
        time.sleep(0.1)
    return s0, errors


def test_page_plays_and_steers_on_the_example_graph(browser, example_run, tmp_path):
    """No console errors; a picture that is not blank and changes; time advancing at the data's rate
    against wall time; steer() turns the character 120° within 10 s."""
    _open(browser, page(example_run, tmp_path))
    time.sleep(1.0)
    a = _canvas_pixels(browser)
    t0, w0 = browser.execute_script("return window.stmclViewer.state().time"), time.time()
    time.sleep(1.5)
    b = _canvas_pixels(browser)
    t1, w1 = browser.execute_script("return window.stmclViewer.state().time"), time.time()
    _shot(browser, "example-playing")
    assert a.std() > 5 and b.std() > 5, "a blank canvas"
    assert np.abs(a - b).mean() > 0.1, "the picture did not change over 1.5 s"
    assert 0.6 * (w1 - w0) <= t1 - t0 <= 1.4 * (w1 - w0) + 0.1, (t0, t1, w1 - w0)  # no drift against wall time
    s0, errors = _steer_and_watch(browser)
    _shot(browser, "example-steered-120")
    reached = [t for t, err in errors if err <= 20.0]
    assert reached, f"the heading never came within 20° of the command: {errors[-5:]}"
    _left_key_turns_left(browser)
    _camera_goes_behind(browser)
    assert not _errors(browser), _errors(browser)


def _camera_goes_behind(browser):
    """c puts the camera behind the character (its eye opposite the heading), and c again lets it be."""
    browser.find_element("tag name", "body").send_keys("c")
    time.sleep(2.5)
    s = browser.execute_script("return window.stmclViewer.state()")
    assert s["camera"]["behind"], s["camera"]
    assert abs((s["camera"]["yaw"] - (s["heading"] + 180) + 180) % 360 - 180) < 25, s
    browser.find_element("tag name", "body").send_keys("c")
    assert not browser.execute_script("return window.stmclViewer.state()")["camera"]["behind"]


def _left_key_turns_left(browser):
    """Issue 25 item 1: ← adds 30° to the commanded heading, and three of them take the character to its own
    left: from heading h it faces (sin h, cos h) in (x, z) and its left is (cos h, −sin h) (Y up, facing +Z the
    left hip is at +X). The page shows the actual speed too."""
    from selenium.webdriver.common.keys import Keys

    s0 = browser.execute_script("return window.stmclViewer.state()")
    body = browser.find_element("tag name", "body")
    for _ in range(3):
        body.send_keys(Keys.ARROW_LEFT)
    s1 = browser.execute_script("return window.stmclViewer.state()")
    assert (s1["command"]["heading"] - s0["command"]["heading"]) % 360 == pytest.approx(90.0)
    time.sleep(5.0)
    s2 = browser.execute_script("return window.stmclViewer.state()")
    h = np.radians(s0["heading"])
    moved = np.subtract(s2["position"], s0["position"])
    assert moved @ [np.cos(h), -np.sin(h)] > 0.2 * np.linalg.norm(moved), (s0, s2)
    assert s2["speed"] > 0


def test_page_layout_at_small_and_large_windows(browser, example_run, tmp_path):
    """Issue 25 item 1: at 900×600 and 1920×1080 the header is one line, the steering buttons and the canvas lie
    inside the window, and the side panel keeps its place."""
    _open(browser, page(example_run, tmp_path))
    try:
        for width, height in ((900, 600), (1920, 1080)):
            browser.set_window_size(width, height)
            time.sleep(0.5)
            box = browser.execute_script("""
                const r = (el) => { const b = el.getBoundingClientRect(); return [b.left, b.top, b.right, b.bottom]; };
                return {w: innerWidth, h: innerHeight, header: r(document.querySelector("header")),
                        canvas: r(document.getElementById("view")), aside: r(document.querySelector("aside")),
                        buttons: [...document.querySelectorAll("#steer button")].map(r),
                        controls: [...document.querySelectorAll("header > label:not([hidden]), header > button, header > input")].map(r)};""")
            w, h = box["w"], box["h"]
            assert box["header"][3] - box["header"][1] < 45, (width, box["header"])  # one line of controls
            for left, top, right, bottom in box["buttons"] + [box["canvas"]]:
                assert 0 <= left < right <= w and 0 <= top < bottom <= h, (width, height, box)
            assert all(right <= w for _, _, right, _ in box["controls"]), (width, box["controls"])  # none cut off
            assert box["aside"][2] <= w and box["aside"][2] - box["aside"][0] >= 200, box
            assert box["canvas"][2] - box["canvas"][0] >= 300, box
            _shot(browser, f"example-layout-{width}x{height}")
    finally:
        browser.set_window_size(1400, 900)
    assert not _errors(browser), _errors(browser)


def test_page_panels(browser, example_run, tmp_path):
    """Clicking a hub shows its members, an edge plays it, a clip row plays its first edge; --motion plays."""
    walk = tmp_path / "walk.bvh"
    run_ok("synth", example_run, "--walk", "4", "-o", walk)
    _open(browser, page(example_run, tmp_path, "--motion", walk))
    browser.find_elements("css selector", "#graph .hub")[0].click()
    time.sleep(0.5)
    s = browser.execute_script("return window.stmclViewer.state()")
    assert s["mode"] == "hub" and s["hub"] is not None
    assert "members" in browser.find_element("id", "graph-info").text
    _shot(browser, "example-hub")
    edge = browser.find_elements("css selector", "#graph .edge")[0]  # a thin curve: clicked where it runs
    browser.execute_script("arguments[0].dispatchEvent(new MouseEvent('click', {bubbles: true}))", edge)
    time.sleep(0.3)
    s = browser.execute_script("return window.stmclViewer.state()")
    assert s["mode"] == "edge" and s["edge"] is not None
    browser.find_element("xpath", "//summary[text()='Clips']").click()  # the clips panel starts folded
    browser.find_element("css selector", "#clips tbody tr:not(.unused)").click()
    time.sleep(0.3)
    assert browser.execute_script("return window.stmclViewer.state().mode") == "edge"
    browser.execute_script("window.stmclViewer.setMode('motion:0')")
    time.sleep(1.0)
    s = browser.execute_script("return window.stmclViewer.state()")
    assert s["mode"] == "motion" and s["time"] > 0.3
    _shot(browser, "example-motion")
    assert browser.find_elements("css selector", "#overview img"), "no distance overview on the page"
    assert not _errors(browser), _errors(browser)


def test_page_decodes_what_synth_plays(browser, example_run, tmp_path):
    """The page's decoded joint positions equal view_data's float arrays within half a quantization step (and
    float32 rounding), and its junctions A(e, e') equal synth's (float64 both sides)."""
    from stmcl.stages.synth import load_graph
    from stmcl.stages.view import view_data

    _open(browser, page(example_run, tmp_path))
    data, arrays = view_data(example_run)
    for name in ("positions", "members", "heading"):
        want = arrays[name].ravel()
        got = np.array(browser.execute_script("return window.stmclViewer.values(arguments[0], 0, arguments[1])",
                                              name, len(want)))
        tol = 0.5 * data["quantized"][name]["step"] if name in data["quantized"] else 0.0
        assert got.shape == want.shape and np.abs(got - want).max() <= tol + 1e-6 * np.abs(want).max(), name
    g = load_graph(example_run)
    sample = list(range(0, len(g.edges), max(1, len(g.edges) // 40)))
    got = browser.execute_script("return arguments[0].map((e) => window.stmclViewer.data && "
                                 "Array.from({length: arguments[1][e]}, (_, k) => window.stmclViewer.junction(e, k)))",
                                 sample, [len(s) for s in g.succ])  # one round trip for every junction sampled
    for n, junctions in zip(sample, got):
        assert len(junctions) == len(g.succ[n]) and np.abs(np.array(junctions) - g.succ_A[n]).max() < 1e-9 * g.height, n
    assert not _errors(browser), _errors(browser)


def test_page_steers_on_the_shared_graph(browser, varied_snap, tmp_path):
    """The shared corpus with its varied folder: the page plays and steer() turns the character 120°."""
    _open(browser, page(varied_snap[0], tmp_path))
    time.sleep(0.5)
    s0, errors = _steer_and_watch(browser)
    _shot(browser, "shared-varied-steered-120")
    assert any(err <= 20.0 for _, err in errors), errors[-5:]
    assert errors[-1][0] > s0["time"] + 5
    assert not _errors(browser), _errors(browser)
    assert math.isfinite(errors[-1][1])
    # components that do not join: the page starts in the one that moves most, and its list switches
    firsts = browser.execute_script("return Array.from(document.querySelectorAll('#component option'), o => o.value)")
    kept = json.loads((varied_snap[0] / "graph.json").read_text())["parameters"]["components_kept"]
    assert len(firsts) == (len(kept) if len(kept) > 1 else 0)
    if len(firsts) > 1:
        assert browser.find_element("id", "component-label").is_displayed()
        for first in firsts[:3]:
            browser.execute_script("const s = document.getElementById('component'); s.value = arguments[0]; "
                                   "s.dispatchEvent(new Event('change'))", first)
            time.sleep(0.3)
            e = browser.execute_script("return window.stmclViewer.state().edge")
            component = browser.execute_script("return window.stmclViewer.component(arguments[0])", e)
            want = browser.execute_script("return window.stmclViewer.component(arguments[0])", int(first))
            assert component == want, (first, e)
        assert not _errors(browser), _errors(browser)


def test_page_lives_whatever_the_names(browser, example_run, tmp_path):
    """Issue 26 item 8: clip and joint names that would end or re-enter the script element, or that look like the
    template's placeholders, leave the page alive: it becomes ready, logs no error and shows the names as text."""
    from stmcl.stages.view import render_page, view_data

    hostile = ["<!--<script>", "</script><b>x", "/*{{JS}}*/", "{{TITLE}}", "/*{{DATA}}*/ & \u2028"]
    data, arrays = view_data(example_run)
    renamed = {c["name"]: hostile[k % len(hostile)] + f" {k}" for k, c in enumerate(data["clips"])}
    for c in data["clips"]:
        c["name"] = renamed[c["name"]]
    for e in data["edges"]:
        e["clip"] = renamed.get(e["clip"], e["clip"])
    for k, name in enumerate(hostile):
        data["joints"][k] = name
    data["run"] = "/*{{CSS}}*/ <!--<script>"
    page = tmp_path / "hostile.html"
    page.write_text(render_page(data, arrays), encoding="utf-8")
    _open(browser, page)
    assert _errors(browser) == []
    shown = browser.execute_script("return JSON.parse(document.getElementById('stmcl-data').textContent).data")
    assert [c["name"] for c in shown["clips"]] == [c["name"] for c in data["clips"]]
    assert shown["joints"] == data["joints"] and shown["run"] == data["run"]
    assert browser.title == f"stmcl view: {data['run']}"
