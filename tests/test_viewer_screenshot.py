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

from windfarm_apc.base.zenoh_config import free_tcp_port
from windfarm_apc_services.telemetry import viewer

REPO_ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = "/usr/bin/chromium"


def test_web_mode_serves_the_viewer_page_and_the_grpc_stream(tmp_path) -> None:
    web_port, grpc_port = free_tcp_port(), free_tcp_port()
    session = viewer.open_viewer(
        "web", web_port=web_port, grpc_port=grpc_port, record_path=tmp_path / "also.rrd"
    )
    try:
        assert session.mode == "web"
        assert session.url == (
            f"http://127.0.0.1:{web_port}/?url=rerun+http://127.0.0.1:{grpc_port}/proxy"
        )
        page = httpx.get(session.url, timeout=10.0)
        assert page.status_code == 200 and "wasm" in page.text.lower()
        with socket.create_connection(("127.0.0.1", grpc_port), timeout=2.0):
            pass  # the gRPC server the page reads from accepts connections
        viewer.log_styling(session.recording, ["T1"])
    finally:
        session.close()
    assert (tmp_path / "also.rrd").stat().st_size > 0  # --record alongside the web viewer
    assert viewer.open_viewer("none") is None  # nothing to log to


def test_the_page_server_binds_the_given_address_and_stops_with_the_session() -> None:
    import psutil

    web_port = free_tcp_port()
    session = viewer.open_viewer("web", web_port=web_port, grpc_port=free_tcp_port())
    try:
        server = psutil.Process(session.page_server.pid)
        listening = {
            (c.laddr.ip, c.laddr.port)
            for c in server.net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN
        }
        assert listening == {("127.0.0.1", web_port)}  # the page only, on loopback
    finally:
        session.close()
    assert session.page_server.poll() is not None  # no page server left behind
    with socket.socket() as again:
        again.bind(("127.0.0.1", web_port))  # the port is free again


def test_a_taken_web_port_is_an_error_and_leaves_no_grpc_server() -> None:
    grpc_port = free_tcp_port()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(OSError, match=f"web viewer port 127.0.0.1:{port} is taken"):
            viewer.open_viewer("web", web_port=port, grpc_port=grpc_port)
    with socket.socket() as again:
        again.bind(("127.0.0.1", grpc_port))  # the session's gRPC server went with it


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
    subprocess.run(
        [
            sys.executable,
            str(REPO_ROOT / "scripts" / "viewer_screenshot.py"),
            "--source",
            "feed",
            "--out",
            str(out),
            "--load",
            "20",
            "--wait",
            "20",
        ],
        cwd=REPO_ROOT,
        check=True,
        timeout=300,
    )
    image = np.asarray(Image.open(out).convert("RGB"), dtype=float)
    assert image.shape[0] >= 800 and image.shape[1] >= 1200
    # not a blank or loading page: many distinct colours, and the map's viridis yellow
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 500
    yellow = (image[..., 0] > 230) & (image[..., 1] > 210) & (image[..., 2] < 80)
    assert yellow.mean() > 0.01


def test_a_viewer_gone_does_not_block_logging_nor_lose_the_recording(tmp_path) -> None:
    """Spawn mode whose viewer is gone (nobody on the port): logging returns at once, closing
    does not raise, and the .rrd saved alongside is whole."""
    import time

    import rerun as rr
    from rerun.chunk import RrdReader

    from windfarm_apc.base import trace

    rows = trace.TraceBuffer()
    for k in range(600):
        rows.append(
            trace.turbine_row(
                k,
                k * 0.1,
                "T1",
                p_dem_w=5e6,
                p_gen_w=4.9e6 + k,
                saturated=False,
                mode="tracking",
                pitch_deg=1.0,
                rotor_speed_rad_s=0.9,
                rotor_wind_speed_m_s=9.0,
                generator_torque_n_m=6e6,
                thrust_n=7e5,
                available_power_w=6e6,
            )
        )
        rows.append(
            trace.farm_row(
                k,
                k * 0.1,
                reference_w=5e6,
                total_p_dem_w=5e6,
                total_p_gen_w=4.9e6 + k,
                total_available_power_w=6e6,
                total_thrust_n=7e5,
                error_w=1e5 - k,
                integrator_w=0.0,
                n_saturated=0,
            )
        )
    path = tmp_path / "kept.rrd"
    rec = rr.RecordingStream(viewer.APPLICATION_ID)
    rec.set_sinks(
        rr.GrpcSink(f"rerun+http://127.0.0.1:{free_tcp_port()}/proxy"), rr.FileSink(str(path))
    )
    session = viewer.ViewerSession(rec, "spawn", record_path=path)
    started = time.perf_counter()
    viewer.log_trace(rec, rows.table())
    assert time.perf_counter() - started < 2.0
    session.close()  # the gRPC flush fails after its timeout: logged, not raised
    n = sum(
        c.num_rows
        for c in RrdReader(path).stream().collect().stream()
        if c.entity_path == "/farm/power_mw" and not c.is_static
    )
    assert n == 600
