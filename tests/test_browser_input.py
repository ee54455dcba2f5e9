"""The bench's mouse (web.browser.CdpMouse) in Debian's Chromium: every move it sends without
waiting reaches the page, as pointer events with the left button held between down and up."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

playwright_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright")
from web.browser import (  # noqa: E402
    CHROMIUM,
    CdpMouse,
    launch,
)

pytestmark = pytest.mark.slow  # a real browser

if not Path(CHROMIUM).exists():
    if os.environ.get("CI"):
        raise RuntimeError("Debian's chromium is missing in CI (apt-get install chromium)")
    pytest.skip("Debian's chromium is not installed", allow_module_level=True)

# Each pointer event with the moves coalesced in it and the buttons held.
PAGE = """<html><body style="margin:0"><div style="width:100vw;height:100vh"></div><script>
window.__seen = {events: 0, moves: 0, held: 0, downs: 0, ups: 0};
addEventListener('pointermove', (e) => {
  const n = Math.max(1, e.getCoalescedEvents().length);
  __seen.events++; __seen.moves += n; if (e.buttons === 1) __seen.held += n;
});
addEventListener('pointerdown', () => __seen.downs++);
addEventListener('pointerup', () => __seen.ups++);
</script></body></html>"""


def test_every_move_sent_unawaited_reaches_the_page(tmp_path):
    with playwright_api.sync_playwright() as pw:
        context = launch(pw, tmp_path, 400, 300, devtools=True)
        page = context.pages[0] if context.pages else context.new_page()
        # Served from loopback, a secure context: getCoalescedEvents exists only there.
        page.route(
            "http://127.0.0.1:9/", lambda route: route.fulfill(body=PAGE, content_type="text/html")
        )
        page.goto("http://127.0.0.1:9/")
        mouse = CdpMouse(tmp_path)
        mouse.move(10, 10)
        mouse.down(10, 10)
        for k in range(40):  # all sent before any reply is read
            mouse.move(20 + 5 * k, 50)
        mouse.up(215, 50)
        mouse.wait_acked(60.0)
        seen = page.evaluate("() => window.__seen")
        mouse.close()
        context.close()
    assert mouse.errors == []
    assert mouse.sent == mouse.acked == 43
    assert seen["downs"] == seen["ups"] == 1
    assert seen["held"] == 40  # the drag's moves, each with the left button held
    assert seen["moves"] == 41  # and the hover move before the press
    assert seen["events"] <= seen["moves"]
