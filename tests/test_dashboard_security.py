"""Who the dashboard obeys: a websocket from a foreign Origin is refused (HTTP 403) and counted, a
dashboard with a token wants it on the page and on the websocket, and a port out of range or one
that cannot be bound is an error at construction instead of a hang. Raw protocol checks with the
``websockets`` package, and the same checks from a real browser (Debian chromium + playwright)."""

from __future__ import annotations

import base64
import http.server
import logging
import os
import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from typing import Any

import msgspec
import pytest
import viser
import zstandard
from browser import browser_page, require_browser
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

import twin.dashboard as dashboard_module
from twin.dashboard import PANELS, Dashboard, DashboardStartError
from twin.errors import TwinConfigError, TwinError

TOKEN = "test-token-0123456789abcdef"
EVIL = "http://evil.example"
PROTOCOL = f"viser-v{viser.__version__}"


def _within(seconds: float, fn: Callable[[], Any]) -> Any:
    """Run ``fn`` in a daemon thread: its result, or the exception it raised; fails if it hangs."""
    out: dict[str, Any] = {}

    def run() -> None:
        try:
            out["value"] = fn()
        except BaseException as e:  # handed back to the test
            out["error"] = e

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), f"still running after {seconds} s (hung)"
    return out.get("error", out.get("value"))


def _wait(pred: Callable[[], Any], timeout_s: float) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return True
        time.sleep(0.05)
    return bool(pred())


@pytest.fixture
def dash() -> Iterator[Dashboard]:
    d = _within(30, lambda: Dashboard(port=0, show_3d=False))
    assert isinstance(d, Dashboard), d
    try:
        yield d
    finally:
        d.close()


@pytest.fixture
def token_dash() -> Iterator[Dashboard]:
    d = _within(30, lambda: Dashboard(port=0, show_3d=False, token=TOKEN))
    assert isinstance(d, Dashboard), d
    try:
        yield d
    finally:
        d.close()


def _own_origin(d: Dashboard) -> str:
    return f"http://127.0.0.1:{d.port}"


def _ws(d: Dashboard, *, origin: str | None, path: str = "/", headers: dict[str, str] | None = None):
    return connect(
        f"ws://127.0.0.1:{d.port}{path}",
        origin=origin,  # type: ignore[arg-type]
        additional_headers=headers,
        subprotocols=[PROTOCOL],  # type: ignore[list-item]
        open_timeout=5,
        close_timeout=1,
    )


def _refused_status(d: Dashboard, **kw: Any) -> int | None:
    """The HTTP status a refused upgrade got, or None when the websocket opened."""
    try:
        ws = _ws(d, **kw)
    except InvalidStatus as e:
        return e.response.status_code
    ws.close()
    return None


def _raw_upgrade(port: int, headers: dict[str, str]) -> int:
    """Send a websocket upgrade by hand (any Host header) and return the status code."""
    key = base64.b64encode(os.urandom(16)).decode()
    lines = [
        "GET / HTTP/1.1",
        *(f"{k}: {v}" for k, v in headers.items()),
        "Upgrade: websocket",
        "Connection: Upgrade",
        f"Sec-WebSocket-Key: {key}",
        "Sec-WebSocket-Version: 13",
        f"Sec-WebSocket-Protocol: {PROTOCOL}",
    ]
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(("\r\n".join(lines) + "\r\n\r\n").encode("latin-1"))
        status = s.recv(4096).split(b"\r\n", 1)[0]
    return int(status.split()[1])


def _messages(ws: Any, timeout_s: float) -> Iterator[dict[str, Any]]:
    """Decode the server's frames (zstd-compressed msgpack, see viser.infra._infra) into messages."""
    dctx = zstandard.ZstdDecompressor()
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            raw = ws.recv(timeout=max(0.05, timeout_s - (time.monotonic() - t0)))
        except TimeoutError:
            return
        n = int.from_bytes(raw[0:8], "little")
        m = int.from_bytes(raw[8:16], "little")
        inner = msgspec.msgpack.decode(dctx.decompress(raw[16 : 16 + m], max_output_size=n))
        yield from inner["messages"]


def _button_uuid(ws: Any, label: str) -> str:
    for msg in _messages(ws, 10):
        if msg.get("type") == "GuiButtonMessage" and msg.get("props", {}).get("label") == label:
            return msg["uuid"]
    raise AssertionError(f"no {label!r} button in the first 10 s of messages")


def _press(ws: Any, uuid: str) -> None:
    """Press a button the way viser's client does; viser counts a client as connected (and runs
    its callbacks) from its first camera message."""
    camera = {
        "type": "ViewerCameraMessage",
        "wxyz": [1.0, 0.0, 0.0, 0.0],
        "position": [1.0, 0.0, 0.0],
        "fov": 1.0,
        "near": 0.01,
        "far": 100.0,
        "image_height": 480,
        "image_width": 640,
        "look_at": [0.0, 0.0, 0.0],
        "up_direction": [0.0, 0.0, 1.0],
    }
    ws.send(msgspec.msgpack.encode(camera))
    ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}}))


def _http_get(url: str) -> tuple[int, dict[str, str], bytes]:
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


# -- raw protocol ---------------------------------------------------------------------------------
def test_foreign_origin_is_refused_and_counted(dash):
    assert dash.refused_connections == 0
    assert _refused_status(dash, origin=EVIL) == 403
    assert dash.refused_connections == 1
    # same host, another port: another origin (e.g. any other local web app)
    assert _refused_status(dash, origin=f"http://127.0.0.1:{dash.port + 1}") == 403
    assert _refused_status(dash, origin="null") == 403
    assert _refused_status(dash, origin=f"ftp://127.0.0.1:{dash.port}") == 403
    assert dash.refused_connections == 4


def test_own_origin_and_originless_local_clients_are_accepted(dash):
    with _ws(dash, origin=_own_origin(dash)) as ws:
        assert next(_messages(ws, 10), None) is not None, "accepted but nothing was served"
    with _ws(dash, origin=None) as ws:  # a local non-browser process (browsers always send Origin)
        assert next(_messages(ws, 10), None) is not None
    assert dash.refused_connections == 0


def test_dns_rebinding_host_is_refused_without_a_token(dash):
    # a page on evil.example:<port> whose name was re-pointed at 127.0.0.1: Origin matches Host
    host = f"evil.example:{dash.port}"
    assert _raw_upgrade(dash.port, {"Host": host, "Origin": f"http://{host}"}) == 403
    assert dash.refused_connections == 1
    local = f"localhost:{dash.port}"
    assert _raw_upgrade(dash.port, {"Host": local, "Origin": f"http://{local}"}) == 101
    assert dash.refused_connections == 1


def test_refusals_are_logged_once_per_reason_with_bounded_text(dash, caplog):
    caplog.set_level(logging.WARNING, logger="twin.dashboard")
    long_origin = "http://" + "x" * 5000 + ".example"
    for _ in range(3):
        assert _refused_status(dash, origin=long_origin) == 403
    assert dash.refused_connections == 3
    records = [r for r in caplog.records if r.name == "twin.dashboard"]
    assert len(records) == 1, [r.getMessage() for r in records]
    assert records[0].levelno == logging.WARNING
    assert len(records[0].getMessage()) < 300, records[0].getMessage()


def test_foreign_origin_cannot_press_start(dash):
    opened = False
    try:
        with _ws(dash, origin=EVIL) as ws:  # must not open; if it does, try what an attacker would
            opened = True
            _press(ws, _button_uuid(ws, "start"))
            time.sleep(0.5)
    except InvalidStatus as e:
        assert e.response.status_code == 403
    assert not opened, "a foreign-Origin websocket was accepted"
    time.sleep(0.3)
    assert dash.commands.empty(), dash.commands.get_nowait()
    # the same press from the dashboard's own origin does reach the loop: the check above is real
    with _ws(dash, origin=_own_origin(dash)) as ws:
        _press(ws, _button_uuid(ws, "start"))
        assert _wait(lambda: not dash.commands.empty(), 5)
    assert dash.commands.get_nowait() == ("start", None)


def test_token_is_required_on_the_websocket(token_dash):
    d = token_dash
    assert d.token == TOKEN
    assert d.url == f"http://localhost:{d.port}/?token={TOKEN}"
    own = _own_origin(d)
    assert _refused_status(d, origin=own) == 403
    assert _refused_status(d, origin=None) == 403
    assert _refused_status(d, origin=own, path="/?token=wrong-token-0123456789") == 403
    assert _refused_status(d, origin=own, headers={"Cookie": f"twin_dashboard_token_{d.port}=nope"}) == 403
    assert _refused_status(d, origin=EVIL, path=f"/?token={TOKEN}") == 403  # a token does not excuse Origin
    assert d.refused_connections == 5
    assert _refused_status(d, origin=own, path=f"/?token={TOKEN}") is None
    assert _refused_status(d, origin=None, path=f"/?token={TOKEN}") is None
    cookie = {"Cookie": f"other=1; twin_dashboard_token_{d.port}={TOKEN}"}
    assert _refused_status(d, origin=own, headers=cookie) is None
    assert d.refused_connections == 5


def test_token_page_sets_the_cookie_and_the_page_without_it_is_refused(token_dash):
    d = token_dash
    status, _, _ = _http_get(f"http://127.0.0.1:{d.port}/")
    assert status == 403
    status, _, _ = _http_get(f"http://127.0.0.1:{d.port}/?token=wrong")
    assert status == 403
    status, headers, body = _http_get(f"http://127.0.0.1:{d.port}/?token={TOKEN}")
    assert status == 200 and b"<html" in body.lower()
    cookie = headers.get("Set-Cookie", "")
    assert cookie.startswith(f"twin_dashboard_token_{d.port}={TOKEN};"), cookie
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie


def test_token_for_non_loopback_hosts():
    assert dashboard_module._resolve_token("127.0.0.1", None) is None
    assert dashboard_module._resolve_token("localhost", None) is None
    generated = dashboard_module._resolve_token("0.0.0.0", None)
    assert isinstance(generated, str) and len(generated) >= 20
    assert generated != dashboard_module._resolve_token("192.168.1.10", None)
    assert dashboard_module._resolve_token("192.168.1.10", TOKEN) == TOKEN
    for bad in ("", "short", "has space in it 0123", "x" * 1000, "semi;colon0123456"):
        with pytest.raises(TwinConfigError):
            dashboard_module._resolve_token("127.0.0.1", bad)


# -- construction ---------------------------------------------------------------------------------
@pytest.mark.parametrize("port", [70000, -1, 65536, 1.5, "8080", True])
def test_bad_port_is_a_config_error_not_a_hang(port):
    t0 = time.monotonic()
    err = _within(10, lambda: Dashboard(port=port, show_3d=False))
    if isinstance(err, Dashboard):
        err.close()
    assert isinstance(err, TwinConfigError), repr(err)
    assert "port" in str(err) and "\n" not in str(err)
    assert time.monotonic() - t0 < 5


@pytest.fixture
def port_65535_busy() -> Iterator[None]:
    s = socket.socket()
    try:
        s.bind(("127.0.0.1", 65535))
    except OSError:
        s.close()
        pytest.skip("port 65535 is in use here")
    s.listen()
    try:
        yield
    finally:
        s.close()


def test_busy_last_port_is_a_clear_error(port_65535_busy):
    # viser moves on to the next port when one is busy: past 65535 its server thread dies
    err = _within(10, lambda: Dashboard(port=65535, show_3d=False))
    if isinstance(err, Dashboard):
        err.close()
    assert isinstance(err, TwinConfigError), repr(err)
    assert "65535" in str(err)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # viser's, expected
def test_server_thread_dying_before_it_listens_is_an_error_not_a_hang(port_65535_busy, monkeypatch):
    monkeypatch.setattr(dashboard_module, "_check_bindable", lambda host, port: None)
    err = _within(15, lambda: Dashboard(port=65535, show_3d=False))
    if isinstance(err, Dashboard):
        err.close()
    assert isinstance(err, TwinError), repr(err)


def test_the_viser_hook_is_in_place(dash):
    # a viser or websockets upgrade that moves the hook fails at construction; this checks it fired
    assert dash._gate.hooked


def test_a_moved_viser_hook_is_an_error_at_construction(monkeypatch):
    import types

    from viser.infra import _infra

    # viser no longer reaching websockets.asyncio.server.serve through the module attribute
    stand_in = types.SimpleNamespace(asyncio=types.SimpleNamespace(server=types.SimpleNamespace()))
    with monkeypatch.context() as m:
        m.setattr(_infra, "websockets", stand_in)
        err = _within(10, lambda: Dashboard(port=0, show_3d=False))
    assert isinstance(err, DashboardStartError) and "viser" in str(err), repr(err)

    # a viser that starts without calling serve(process_request=...) the way the hook expects
    stopped = []

    class Server:
        def __init__(self, **_: Any) -> None:
            pass

        def stop(self) -> None:
            stopped.append(True)

    fake = types.SimpleNamespace(ViserServer=Server, __version__="0")
    err = _within(
        10, lambda: dashboard_module._start_viser(fake, "127.0.0.1", 0, dashboard_module._Gate(token=None))
    )
    assert isinstance(err, DashboardStartError), repr(err)
    assert stopped == [True]


# -- a real browser -------------------------------------------------------------------------------
EVIL_PAGE = """<!doctype html><html><body><script>
window.result = "pending";
const ws = new WebSocket("ws://127.0.0.1:%(port)d/", ["%(protocol)s"]);
ws.onopen = () => { window.result = "open"; };
ws.onerror = () => { if (window.result === "pending") window.result = "error"; };
ws.onclose = () => { if (window.result === "pending") window.result = "closed"; };
</script></body></html>"""

CHARTS_JS = "() => Object.keys((window.__viserTestpoints || {}).uplots || {}).length"


@pytest.fixture
def evil_site(dash) -> Iterator[str]:
    page = (EVIL_PAGE % {"port": dash.port, "protocol": PROTOCOL}).encode()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *args: Any) -> None:
            pass

    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}/"
    finally:
        srv.shutdown()
        srv.server_close()


def test_browser_page_of_another_origin_cannot_open_the_websocket(dash, evil_site):
    require_browser()
    with browser_page(evil_site) as page:
        assert _wait(lambda: page.evaluate("window.result") != "pending", 15), "the websocket never settled"
        assert page.evaluate("window.result") in ("error", "closed")
        assert dash.refused_connections >= 1
        refused = dash.refused_connections
        # the dashboard's own page, in the same browser, connects and works
        page.goto(dash.url)
        assert _wait(lambda: page.evaluate(CHARTS_JS) >= 5, 20), "the uPlot charts did not appear"
        for title in PANELS:
            assert page.get_by_text(title, exact=False).count() >= 1, f"panel {title!r} missing"
        assert page.get_by_text("waiting for the first tick").count() >= 1
        assert dash.refused_connections == refused


def test_browser_with_the_token_url_connects_and_controls_work(token_dash):
    require_browser()
    d = token_dash
    with browser_page(d.url) as page:
        assert _wait(lambda: page.evaluate(CHARTS_JS) >= 5, 20), "the uPlot charts did not appear"
        assert page.get_by_text("waiting for the first tick").count() >= 1
        page.get_by_role("button", name="start").click(timeout=5000)
        assert _wait(lambda: not d.commands.empty(), 5), "the start button did not reach the loop"
        assert d.commands.get_nowait() == ("start", None)
        assert d.refused_connections == 0
        # a reload without the query still connects: the page's cookie carries the token
        page.goto(f"http://localhost:{d.port}/")
        assert _wait(lambda: page.evaluate(CHARTS_JS) >= 5, 20), "no charts after a reload without token"
        assert d.refused_connections == 0
        # a browser without the cookie gets no page without the token
        other = page.context.browser.new_context()
        try:
            response = other.new_page().goto(f"http://localhost:{d.port}/")
            assert response is not None and response.status == 403
        finally:
            other.close()
        assert d.refused_connections >= 1  # the page, and whatever else the browser asks for (favicon)
        assert all(reason.startswith("page request without the token") for reason in d.refusals), d.refusals


def test_heat_maps_share_one_fixed_perceptual_scale():
    """A colour means the same force in every frame and on both pads (viridis from 0 to FIELD_SCALE_N):
    the same value maps to the same pixel whatever else the field holds, brighter means more, and a
    value over the scale saturates instead of rescaling the frame."""
    import numpy as np

    from twin.dashboard import FIELD_SCALE_N, colorbar_rgb, heatmap_rgb

    a = np.zeros((20, 20))
    a[0, 0] = 0.02
    b = a.copy()
    b[5, 5] = 10.0 * FIELD_SCALE_N  # a hot spot elsewhere must not change the pixel at (0, 0)
    ia, ib = heatmap_rgb(a, scale=1), heatmap_rgb(b, scale=1)
    top = heatmap_rgb(np.full((20, 20), FIELD_SCALE_N), scale=1)[0, 0]
    assert (ia[0, 0] == ib[0, 0]).all() and (ib[5, 5] == top).all()
    bar = colorbar_rgb(width=64).astype(float)
    lum = bar[0] @ np.array([0.2126, 0.7152, 0.0722])
    assert np.all(np.diff(lum) >= -1.0)  # brighter with force all the way up: perceptually ordered


def test_tangential_arrows_start_on_the_pad_and_point_along_f_t():
    """A taxel pushed sideways (along the pad's x, the approach axis) draws a segment from its place on
    the left pad along the world's approach direction, of length TANGENTIAL_ARROW_M_PER_N per N; a
    taxel pressed straight draws none."""
    import math

    import numpy as np

    from twin.dashboard import TANGENTIAL_ARROW_M_PER_N, tangential_segments

    pos = np.zeros((400, 3))
    forces = np.zeros((400, 3))
    normals = np.tile([0.0, 0.0, 1.0], (400, 1))
    forces[0] = [0.05, 0.0, 0.2]  # 0.05 N along the pad's x
    forces[1] = [0.0, 0.0, 0.3]  # normal only
    frame = {"3D_Positions": pos, "3D_Forces": forces, "3D_Normals": normals}
    tcp = [0.45, 0.0, 0.1, math.pi, 0.0, 0.0]  # tool z pointing down
    seg = tangential_segments(frame, tcp, 0, width_mm=40.0)
    assert seg.shape == (1, 2, 3)
    start, end = seg[0]
    # the left pad sits 20 mm along the tool's y, which points along -y of the world when flipped about x
    assert np.allclose(start, [0.45, -0.02, 0.1], atol=1e-9)
    # the pad's x is the tool's z, straight down in the world
    assert np.allclose(end - start, [0.0, 0.0, -0.05 * TANGENTIAL_ARROW_M_PER_N], atol=1e-9)
