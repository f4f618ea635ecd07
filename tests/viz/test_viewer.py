"""The viser viewer: in-process behaviour, a port in use, and a real headless-Chromium session."""

from __future__ import annotations

import base64
import io
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from tests.viz.test_recorder import tiny_toml
from twin.errors import TwinError
from twin.viz import layers
from twin.viz.episode import run_episode
from twin.viz.screenshot import Chromium, find_chromium

CHROMIUM = find_chromium()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def episode(tiny_scenario):  # noqa: ANN001, ANN201
    return run_episode(tiny_scenario, 2)


def test_viewer_in_process(tiny_scenario, episode) -> None:  # noqa: ANN001
    from twin.viz.viewer import Viewer

    port = free_port()
    v = Viewer(tiny_scenario, episode, port=port)
    try:
        assert v.server.get_port() == port and v.url == f"http://127.0.0.1:{port}"
        # a second viewer on the same port: one clear line, not viser's silent port + 1
        with pytest.raises(TwinError, match=f"port {port} is in use; pick another with --port"):
            Viewer(tiny_scenario, episode, port=port)
        # positions go out as float32
        assert v.users[1].points.dtype == np.float32 and v.links[True].points.dtype == np.float32
        # timeline: moving the slider moves the UAVs and the clock
        v.slider.value = len(episode.frames) - 1
        last = episode.frames[-1]
        assert np.allclose(v.uav_nodes[0].position, last.uavs[0]) and v.clock.value == f"{last.t_s:.0f}"
        assert "alt [m]" in v.uav_info.content
        # clicking a URLLC user shows its P_f history
        chk = episode.checks[-1]
        col = int(chk.users[0])
        xy = last.xy[np.flatnonzero(last.users == col)[0]]
        assert v.select_at(xy) == col
        assert v.pf_plot.visible and "P_f" in v.user_info.content
        assert v.select_at(np.array([-1e5, -1e5])) is None
        # layer toggles hide their layers
        v.toggles["buildings"].value = False
        v.toggles["LoS links"].value = False
        assert not v.buildings.visible and not v.links[True].visible
        v.toggle_play()
        assert v.play.label == "Pause"
    finally:
        v.stop()
        v.stop()  # safe twice


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium is not installed (apt-get install -y chromium)")
def test_browser_shows_the_city(tiny_scenario, cache_root: Path, tmp_path: Path) -> None:  # noqa: ANN001
    from PIL import Image

    port = free_port()
    scn = tiny_toml(tmp_path)
    server = subprocess.Popen([sys.executable, "-m", "twin.cli", "view", str(scn), "--port", str(port),
                               "--steps", "2", "--cache-dir", str(cache_root)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    browser = None
    try:
        assert server.stdout is not None
        deadline = time.monotonic() + 180
        seen = []
        while time.monotonic() < deadline:
            line = server.stdout.readline()
            if not line:
                pytest.fail(f"twin view exited early (rc {server.poll()}): {''.join(seen)}")
            seen.append(line)
            if "twin viewer on" in line:
                break
        assert f"http://127.0.0.1:{port}" in "".join(seen)
        browser = Chromium(tempfile.mkdtemp(dir=tmp_path, prefix="chromium-"))
        browser.call("Page.enable")
        browser.call("Page.navigate", url=f"http://127.0.0.1:{port}")
        # the viewer's controls arrive over the websocket
        deadline = time.monotonic() + 90
        text = ""
        while time.monotonic() < deadline:
            text = str(browser.eval("document.body ? document.body.innerText : ''") or "")
            if all(w in text for w in ("Timeline", "Play", "Layers", "buildings", "mobility regions", "UAVs")):
                break
            time.sleep(0.5)
        for word in ("Timeline", "frame", "Play", "Layers", "buildings", "roads", "users URLLC", "LoS links",
                     "mobility regions", "samples", "UAVs", "alt [m]", "Selected user"):
            assert word in text, f"{word!r} missing from the page: {text[:500]!r}"
        assert browser.eval("document.querySelectorAll('canvas').length") >= 1
        # the scene: wait until the 3D canvas area is no longer uniform
        shot = tmp_path / "viewer.png"
        deadline = time.monotonic() + 60
        std = 0.0
        while time.monotonic() < deadline:
            time.sleep(2.0)
            png = base64.b64decode(browser.call("Page.captureScreenshot", format="png")["data"])
            img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64)
            w = img.shape[1]
            scene = img[:, int(0.25 * w):int(0.7 * w)]  # left of the control panel, right of the toasts
            std = float(scene.std())
            colours = len(np.unique(scene.reshape(-1, 3).astype(np.uint8), axis=0))
            if std > 15.0 and colours > 200:
                break
        shot.write_bytes(png)
        keep = os.environ.get("TWIN_VIEWER_SCREENSHOT")
        if keep:
            shutil.copyfile(shot, keep)
        assert std > 15.0 and colours > 200, f"the scene looks blank (std {std:.1f}, {colours} colours); see {shot}"
    finally:
        if browser is not None:
            browser.close()
        server.send_signal(signal.SIGTERM)
        try:
            out, _ = server.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
            out, _ = server.communicate()
    assert server.returncode == 0, out
    assert "twin viewer stopped" in out


def test_discs_and_camera() -> None:
    v, f = layers.discs(np.array([[0.0, 0.0], [100.0, 50.0]]), np.array([10.0, 20.0]), 1.5, n=12)
    assert v.shape == (26, 3) and f.shape == (24, 3) and f.max() == 25 and np.allclose(v[:, 2], 1.5)
    assert np.allclose(np.linalg.norm(v[14:, :2] - [100.0, 50.0], axis=1)[1:], 20.0, atol=1e-4)
    assert layers.discs(np.zeros((0, 2)), np.zeros(0), 1.5)[1].shape == (0, 3)
    pts = np.array([[0.0, 0.0, 0.0], [400.0, 300.0, 0.0], [200.0, 150.0, 100.0]])
    pos, look = layers.camera_for(pts, elevation_deg=45.0, fov_deg=50.0)
    assert np.allclose(look[:2], [200.0, 150.0]) and pos[2] > look[2]
    d = pos - look
    assert np.degrees(np.arcsin(d[2] / np.linalg.norm(d))) == pytest.approx(45.0)
    # the half-side (200 m, times the margin) fills half the vertical field of view
    assert np.linalg.norm(d) * np.sin(np.radians(25.0)) == pytest.approx(200.0 * 1.1)


@pytest.mark.parametrize(("name", "fragment"), [("shot.jpg", "the picture is a PNG"),
                                                ("nowhere/shot.png", "does not exist")])
def test_screenshot_bad_path_one_line(tmp_path: Path, name: str, fragment: str) -> None:
    r = subprocess.run([sys.executable, "-m", "twin.cli", "view", "tiny", "--screenshot", str(tmp_path / name)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and fragment in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="headless Chromium is not installed (apt-get install -y chromium)")
def test_view_screenshot(cache_root: Path, tmp_path: Path) -> None:  # noqa: ANN001
    """`twin view --screenshot` serves the viewer, captures it in headless Chromium and stops."""
    from PIL import Image

    out = tmp_path / "view.png"
    r = subprocess.run([sys.executable, "-m", "twin.cli", "view", str(tiny_toml(tmp_path)), "--steps", "2",
                        "--port", str(free_port()), "--cache-dir", str(cache_root), "--screenshot", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert str(out) in r.stdout
    img = Image.open(out)
    assert img.size == (1600, 900)
    from twin.viz.screenshot import scene_drawn

    assert scene_drawn(np.asarray(img.convert("RGB"), dtype=np.int16))
