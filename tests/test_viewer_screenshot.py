"""The served web viewer: the page and its gRPC stream are up (fast, always); a screenshot of
it in headless Chromium shows the panels (slow: only with WINDFARM_APC_BROWSER_TESTS=1 and
Debian's chromium plus the playwright package installed)."""

from __future__ import annotations

import os
import shutil
import socket
from pathlib import Path

import httpx
import numpy as np
import pytest

from windfarm_apc import viewer
from windfarm_apc.bus import free_tcp_port

REPO_ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"


def test_web_mode_serves_the_viewer_page_and_the_grpc_stream(tmp_path) -> None:
    web_port, grpc_port = free_tcp_port(), free_tcp_port()
    session = viewer.open_viewer("web", web_port=web_port, grpc_port=grpc_port,
                                 record_path=tmp_path / "also.rrd")
    try:
        assert session.mode == "web"
        assert session.url == (f"http://127.0.0.1:{web_port}/?url="
                               f"rerun+http://127.0.0.1:{grpc_port}/proxy")
        page = httpx.get(session.url, timeout=10.0)
        assert page.status_code == 200 and "wasm" in page.text.lower()
        with socket.create_connection(("127.0.0.1", grpc_port), timeout=2.0):
            pass  # the gRPC server the page reads from accepts connections
        viewer.log_styling(session.recording, ["T1"])
    finally:
        session.close()
    assert (tmp_path / "also.rrd").stat().st_size > 0  # --record alongside the web viewer
    assert viewer.open_viewer("none") is None  # nothing to log to


def test_a_taken_grpc_port_is_an_error_not_a_silent_viewer() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(OSError, match=f"gRPC port 127.0.0.1:{port} is taken"):
            viewer.open_viewer("web", web_port=free_tcp_port(), grpc_port=port)


def _browser_ready() -> str | None:
    if os.environ.get("WINDFARM_APC_BROWSER_TESTS") != "1":
        return "set WINDFARM_APC_BROWSER_TESTS=1 to run (about a minute of headless Chromium)"
    if not Path(CHROMIUM).exists() and shutil.which("chromium") is None:
        return "needs Debian's chromium (apt-get install chromium)"
    try:
        import playwright  # noqa: F401
    except ImportError:
        return "needs the playwright package (pip install playwright)"
    return None


@pytest.mark.slow
@pytest.mark.skipif(_browser_ready() is not None, reason=str(_browser_ready()))
def test_screenshot_of_the_live_viewer_shows_the_panels(tmp_path) -> None:
    import subprocess
    import sys

    from PIL import Image

    out = tmp_path / "viewer.png"
    subprocess.run([sys.executable, str(REPO_ROOT / "scripts" / "viewer_screenshot.py"),
                    "--source", "feed", "--out", str(out), "--load", "20", "--wait", "20"],
                   cwd=REPO_ROOT, check=True, timeout=300)
    image = np.asarray(Image.open(out).convert("RGB"), dtype=float)
    assert image.shape[0] >= 800 and image.shape[1] >= 1200
    # not a blank or loading page: many distinct colours, and the map's viridis yellow
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 500
    yellow = (image[..., 0] > 230) & (image[..., 1] > 210) & (image[..., 2] < 80)
    assert yellow.mean() > 0.01
