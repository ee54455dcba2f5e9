"""`python -m web.page_probe` (issue 20's scene-by-scene page cost) runs in Debian's Chromium
and counts the page's frames, draw calls and the browser's CPU."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

pytest.importorskip("playwright.sync_api", reason="pip install playwright")
from web.browser import CHROMIUM

pytestmark = pytest.mark.slow  # a real browser

if not Path(CHROMIUM).exists():
    if os.environ.get("CI"):
        raise RuntimeError("Debian's chromium is missing in CI (apt-get install chromium)")
    pytest.skip("Debian's chromium is not installed", allow_module_level=True)


def test_the_probe_counts_a_pushed_page_drawing(tmp_path, capsys) -> None:
    from web.page_probe import main

    argv = ["--scene", "grid", "--seconds", "2", "--settle-s", "1", "--json"]
    main([*argv, "--cloud", str(tmp_path / "unused.npz")])
    r = json.loads(capsys.readouterr().out)
    assert r["scene"] == "grid" and r["force"] == "push"
    assert r["drawn_fps"] > 0 and r["draws_per_frame"] >= 1  # the grid drew in its frames
    assert r["raf_per_s"] >= r["drawn_fps"]
    assert r["cpu_cores"]["chromium_gpu"] > 0  # SwiftShader's process was found and counted
