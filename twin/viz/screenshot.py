"""A picture of a running viewer: headless Chromium loads the page, waits for the scene, captures it.

``twin view NAME --screenshot FILE.png`` serves the episode as ``twin view`` does, points a
headless Chromium (Debian's ``chromium``, driven over the DevTools protocol) at it, waits until
the viewer's controls have arrived and the 3D canvas has drawn the scene and stopped changing,
writes the PNG and stops. The README's picture is made this way (docs/VIEWING.md).
"""

from __future__ import annotations

import base64
import io
import json
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np

from twin import child
from twin.atomic import write_atomic
from twin.errors import TwinError

BROWSERS = ("chromium", "chromium-browser", "google-chrome")
GUI_WORDS = ("Timeline", "Layers", "UAVs")
"""Text the viewer's control panel shows once its GUI has arrived over the websocket."""

HIDE_TOASTS = "document.querySelectorAll('[class*=\"Notification\"]').forEach(e => e.remove())"
"""Removes the page's toasts (headless Chromium renders WebGL in software, and viser says so)."""


def find_chromium() -> str | None:
    """The path of a Chromium-family browser on PATH, or None."""
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Chromium:
    """Headless Chromium driven over the DevTools protocol (one page of ``width`` x ``height``)."""

    def __init__(self, profile: str, width: int = 1280, height: int = 800, binary: str | None = None) -> None:
        from websockets.sync.client import connect

        binary = binary or find_chromium()
        if binary is None:
            raise TwinError("no headless Chromium found; install it (e.g. apt-get install -y chromium)")
        port = _free_port()
        self.proc = subprocess.Popen(
            [binary, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
             "--disable-background-networking", "--disable-component-update", "--no-first-run",
             "--disable-dev-shm-usage", "--hide-scrollbars", f"--user-data-dir={profile}",
             f"--window-size={width},{height}", f"--remote-debugging-port={port}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=child.die_with_parent())
        deadline = time.monotonic() + 60
        while True:
            try:
                tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=2))
                page = next(t for t in tabs if t["type"] == "page")
                break
            except (OSError, StopIteration, ValueError):
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    self.close()
                    raise TwinError("headless Chromium did not open its DevTools port; check that "
                                    f"'{binary} --headless' runs on this machine") from None
                time.sleep(0.2)
        self.ws = connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=30)
        self._id = 0
        self.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                  mobile=False)

    def call(self, method: str, **params: object) -> dict:
        """One DevTools command; its result (an error reply raises TwinError)."""
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=60))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise TwinError(f"Chromium refused {method}: {msg['error'].get('message', msg['error'])}; "
                                    "update Chromium or run without --screenshot")
                return msg.get("result", {})

    def eval(self, js: str) -> object:
        """The value of a JavaScript expression in the page."""
        return self.call("Runtime.evaluate", expression=js, returnByValue=True)["result"].get("value")

    def png(self) -> bytes:
        """The page as PNG bytes."""
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def close(self) -> None:
        ws = getattr(self, "ws", None)
        if ws is not None:
            ws.close()
        self.proc.terminate()
        child.reap(self.proc)


def _pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


def scene_drawn(img: np.ndarray, *, min_std: float = 15.0, min_colours: int = 200) -> bool:
    """Whether the 3D area of a page capture (left of the control panel) shows a scene, not a blank."""
    w = img.shape[1]
    scene = img[:, int(0.05 * w):int(0.7 * w)]
    colours = len(np.unique(scene.reshape(-1, 3).astype(np.uint8), axis=0))
    return float(scene.std()) > min_std and colours > min_colours


def wait_for_page(browser: Chromium, url: str, *, timeout_s: float = 120.0, settle_s: float = 1.0) -> bytes:
    """Load ``url`` and wait until the viewer's GUI has arrived and the scene is drawn and still
    (two captures ``settle_s`` apart that differ by < 0.5 grey levels on average); returns the PNG."""
    browser.call("Page.enable")
    browser.call("Page.navigate", url=url)
    deadline = time.monotonic() + timeout_s
    text = ""
    while time.monotonic() < deadline:
        text = str(browser.eval("document.body ? document.body.innerText : ''") or "")
        if all(w in text for w in GUI_WORDS):
            break
        time.sleep(0.5)
    else:
        raise TwinError(f"the viewer's controls did not arrive in {timeout_s:.0f} s at {url}; try again on a "
                        "quieter machine")
    last_img = None
    while time.monotonic() < deadline:
        time.sleep(settle_s)
        browser.eval(HIDE_TOASTS)
        png = browser.png()
        img = _pixels(png)
        if last_img is not None and scene_drawn(img) and float(np.abs(img - last_img).mean()) < 0.5:
            return png
        last_img = img
    raise TwinError(f"the scene did not finish drawing in {timeout_s:.0f} s at {url}; try again on a quieter "
                    "machine")


def save_png(png: bytes, out: str | Path, *, colours: int = 256) -> Path:
    """Write ``png`` to ``out`` as a palette PNG of ``colours`` colours (a README-sized file)."""
    from PIL import Image

    out = Path(out)
    img = Image.open(io.BytesIO(png)).convert("RGB")
    small = img.quantize(colors=colours, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    return write_atomic(out, lambda f: small.save(f, format="PNG", optimize=True))


def capture(url: str, out: str | Path, *, width: int = 1600, height: int = 900, timeout_s: float = 120.0,
            binary: str | None = None) -> dict[str, Any]:
    """Open ``url`` (a running viewer) in headless Chromium at ``width`` x ``height``, wait for the
    scene (:func:`wait_for_page`) and write it to ``out`` (PNG); returns what was written."""
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="twin-chromium-", ignore_cleanup_errors=True) as profile:
        browser = Chromium(profile, width, height, binary)
        try:
            png = wait_for_page(browser, url, timeout_s=timeout_s)
        finally:
            browser.close()
    path = save_png(png, out)
    return {"screenshot": str(path), "size_px": f"{width}x{height}", "bytes": path.stat().st_size,
            "seconds": round(time.monotonic() - t0, 1)}
