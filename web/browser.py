"""Driving the page with Debian's Chromium through Playwright (bench --ui and the browser tests).

Never a downloaded browser build: `executable_path` is the system's chromium, with a fresh
profile and the flags this machine's closed network needs. WebGL runs in SwiftShader.
"""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import socket
import threading
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from web.drawing import GIZMO_SCALE_M

ARROW_GRAB_M = 0.6 * GIZMO_SCALE_M  # where along the gizmo's +y arrow the mouse takes it
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


DEBUGGING_PORT_FLAG = "--remote-debugging-port=0"  # for CdpMouse: Chromium picks the port


def free_port() -> int:
    """A free TCP port on loopback (for a server the caller starts right away)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(
    playwright: Any,
    profile_dir: Path,
    width: int = 1280,
    height: int = 800,
    devtools: bool = False,
) -> Any:
    """A persistent Chromium context on a fresh profile (`devtools`: also a DevTools port, for
    a `CdpMouse` on the same profile)."""
    if not Path(CHROMIUM).exists():
        raise FileNotFoundError("Debian's chromium is not installed: apt-get install chromium")
    return playwright.chromium.launch_persistent_context(
        str(profile_dir),
        executable_path=CHROMIUM,
        args=[*CHROMIUM_FLAGS, DEBUGGING_PORT_FLAG] if devtools else CHROMIUM_FLAGS,
        headless=True,
        viewport={"width": width, "height": height},
    )


class CdpMouse:
    """A mouse that sends its events over a second DevTools connection without waiting for
    each reply, as an operating system delivers a mouse to the browser.

    Playwright's `mouse.move` waits until the page's renderer has handled the event, which on a
    page that renders a few frames a second is a frame or more: a drag paced by it measured
    its own round trips (16 moves of 600 in 10 s reached a 4 frames/s page), not the page.
    The browser was launched with `launch(..., devtools=True)` on the profile in `profile_dir`.
    """

    def __init__(self, profile_dir: Path, timeout_s: float = 30.0) -> None:
        from websockets.sync.client import connect

        port_file = profile_dir / "DevToolsActivePort"
        wait_until(port_file.exists, timeout_s, "Chromium's DevToolsActivePort file")
        port = int(port_file.read_text().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=timeout_s) as r:
            targets = json.load(r)
        url = next(t for t in targets if t["type"] == "page")["webSocketDebuggerUrl"]
        self._ws = connect(url, max_size=None, open_timeout=timeout_s)
        self.sent = 0  # events sent
        self.acked = 0  # replies: events the page's renderer has handled
        self.errors: list[str] = []
        self._pressed = False
        self._reader = threading.Thread(target=self._read, name="cdp-mouse", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        with contextlib.suppress(Exception):  # the connection closes with the browser
            for message in self._ws:
                reply = json.loads(message)
                if "error" in reply:
                    self.errors.append(str(reply["error"]))
                self.acked += 1

    def _send(self, kind: str, x: float, y: float) -> None:
        self.sent += 1
        params: dict[str, Any] = {
            "type": kind,
            "x": x,
            "y": y,
            "button": "left" if self._pressed or kind != "mouseMoved" else "none",
            "buttons": 1 if self._pressed else 0,
            "clickCount": 0 if kind == "mouseMoved" else 1,
        }
        self._ws.send(
            json.dumps({"id": self.sent, "method": "Input.dispatchMouseEvent", "params": params})
        )

    def move(self, x: float, y: float) -> None:
        """The pointer to (x, y) CSS pixels of the page (not waiting for the page)."""
        self._send("mouseMoved", x, y)

    def down(self, x: float, y: float) -> None:
        """The left button pressed at (x, y)."""
        self._pressed = True
        self._send("mousePressed", x, y)

    def up(self, x: float, y: float) -> None:
        """The left button released at (x, y)."""
        self._pressed = False
        self._send("mouseReleased", x, y)

    def wait_acked(self, timeout_s: float) -> None:
        """Waits until the page handled every event sent."""
        wait_until(lambda: self.acked >= self.sent, timeout_s, "the page to handle the mouse")

    def close(self) -> None:
        """Closes the connection (the browser stays)."""
        self._ws.close()
        self._reader.join(timeout=5.0)


def project(
    point: npt.ArrayLike,
    camera_position: npt.ArrayLike,
    look_at: npt.ArrayLike,
    fov_rad: float,
    width: float,
    height: float,
) -> tuple[float, float]:
    """Pixel (x, y) of a world point for a camera looking at `look_at` with +z up."""
    c, p = np.asarray(camera_position, float), np.asarray(point, float)
    f = np.asarray(look_at, float) - c
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = p - c
    t = math.tan(fov_rad / 2)
    x_ndc = (d @ r) / ((d @ f) * t * (width / height))
    y_ndc = (d @ u) / ((d @ f) * t)
    return (x_ndc + 1) / 2 * width, (1 - y_ndc) / 2 * height


def wait_until(predicate: Callable[[], Any], timeout_s: float, what: str) -> Any:
    """Polls `predicate` until it returns something truthy; raises naming `what`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")


def open_page(
    context: Any, app: Any, timeout_s: float = 90.0, query: str = "", page: Any = None
) -> Any:
    """Opens the app's page (`query`: e.g. "?fixedDpr=1"; in `page`, else a new one) and waits
    for its canvas and its client; every later page action (a click, a wait for a selector)
    may take up to `timeout_s` too."""
    page = context.new_page() if page is None else page
    # Playwright's default of 30 s per action was not enough on the loaded 2-core VM: with the
    # page drawing by software GL, clicks on a visible, stable button timed out while the
    # renderer's main thread was busy (two browser test runs at once, CI of fb1effc).
    page.set_default_timeout(timeout_s * 1000)
    clients_before = len(app.server.get_clients())
    page.goto(f"http://127.0.0.1:{app.config.web.port}/{query}")
    # A light page reloads itself once at a lower pixel ratio (web/panels.py's probe); it has
    # settled once it reported its WebGL renderer and the server sees exactly one more client.
    page.wait_for_function("() => window.__thRenderer !== undefined", timeout=timeout_s * 1000)
    page.wait_for_selector("canvas", timeout=timeout_s * 1000)
    wait_until(
        lambda: len(app.server.get_clients()) == clients_before + 1,
        timeout_s,
        "the browser to connect (once)",
    )
    return page


def grab_y_arrow(page: Any, app: Any) -> tuple[float, float]:
    """Points the camera along -x at the target and returns the pixel of the gizmo's +y arrow.

    On screen +y is then to the right, so a mouse move of +dx pixels drags the target along +y.
    """
    anchor = np.array(app.anchor)
    client = next(iter(app.server.get_clients().values()))
    camera = anchor + np.array([0.6, 0.0, 0.0])
    client.camera.position = tuple(camera)
    client.camera.look_at = tuple(anchor)
    page.wait_for_timeout(3000)  # let the camera and the gizmo settle in the page
    box = page.locator("canvas").first.bounding_box()
    x, y = project(
        anchor + np.array([0.0, ARROW_GRAB_M, 0.0]),
        camera,
        anchor,
        client.camera.fov,
        box["width"],
        box["height"],
    )
    return box["x"] + x, box["y"] + y


def text_field(page: Any, label: str) -> Any:
    """The text input after a viser GUI label (viser's text inputs have no accessible name, and
    the label's `for` names the GUI element, not the input)."""
    import re

    row = page.locator("label", has_text=re.compile(f"^{re.escape(label)}$")).first
    return row.locator("xpath=following::input[1]")
