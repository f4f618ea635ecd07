"""The viser viewer: in-process behaviour, a port in use, and a real headless-Chromium session."""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from tests.viz.test_recorder import tiny_toml
from twin.errors import TwinError
from twin.viz.episode import run_episode

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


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


class _Chromium:
    """Headless Chromium driven over the DevTools protocol (one page)."""

    def __init__(self, profile: str) -> None:
        from websockets.sync.client import connect

        port = free_port()
        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--no-first-run", "--disable-dev-shm-usage", f"--user-data-dir={profile}",
             "--window-size=1280,800", f"--remote-debugging-port={port}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 60
        while True:
            try:
                tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=2))
                page = next(t for t in tabs if t["type"] == "page")
                break
            except (OSError, StopIteration, ValueError):
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    self.close()
                    raise RuntimeError("headless Chromium did not open its DevTools port") from None
                time.sleep(0.2)
        self.ws = connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=30)
        self._id = 0

    def call(self, method: str, **params: object) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=60))
            if msg.get("id") == self._id:
                assert "error" not in msg, msg
                return msg.get("result", {})

    def eval(self, js: str) -> object:
        return self.call("Runtime.evaluate", expression=js, returnByValue=True)["result"].get("value")

    def close(self) -> None:
        ws = getattr(self, "ws", None)
        if ws is not None:
            ws.close()
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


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
        browser = _Chromium(tempfile.mkdtemp(dir=tmp_path, prefix="chromium-"))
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
