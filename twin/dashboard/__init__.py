"""Live dashboard in the browser (viser): the particle histogram, the cf trace with its target band,
the gripper width, normal and tangential force, mu_hat with its credible band (and the true mu on
the twin), the current phase, each sensor's force field as a heat map, and the rig in 3D from the
URDFs.

The runner hands every tick's :class:`~twin.runner.Snapshot` to :meth:`Dashboard.publish`, which
only appends to ring buffers under a lock and returns: it never blocks the control loop. A
separate thread redraws at ``rate_hz`` (15 Hz by default). Operator controls (start, stop,
reset, cf_target, K_p, estimator) are put on :attr:`Dashboard.commands`, a thread-safe queue
the runner drains at the start of each tick.

Who the dashboard obeys. A websocket client can press every control, so the server answers a
websocket upgrade with HTTP 403 unless

* its ``Origin`` (sent by every browser on every websocket upgrade) is the page's own origin,
  i.e. names the host:port of the request's ``Host`` header: a page of any other site, or of
  another port on this machine, open in the operator's browser cannot drive the robot;
* with a token (always when the dashboard listens beyond loopback, see :class:`Dashboard`) it
  carries the token, in the query string (``?token=``, for scripts) or in the cookie that the page
  got when it was opened from the URL with the token: viser's client builds its websocket URL from
  the page's URL without the query string, so the cookie is what carries the token from a browser;
* without a token (loopback only) its ``Host`` names loopback (``localhost``, ``127.0.0.1``,
  ...): a page of a foreign site whose name was re-pointed at 127.0.0.1 (DNS rebinding) sends
  a matching ``Origin`` and ``Host``, but not a loopback ``Host``.

An upgrade without ``Origin`` comes from a local process, not from a browser (browsers cannot
omit it). On loopback without a token it is accepted: a process on this machine can reach the
robot's own interfaces anyway. With a token it must carry the token. With a token the page itself
is served only to a request carrying the token, so the URL without it shows why instead of a page
that never connects. Refusals are counted (:attr:`Dashboard.refused_connections`) and logged once
per reason.

The checks sit in front of viser's own request handler (``process_request`` of
``websockets.asyncio.server.serve``, which viser uses and offers no hook for):
:func:`_start_viser` wraps ``serve`` while its own :class:`viser.ViserServer` starts, and fails
at construction if a viser or websockets upgrade moved that call.

One module for the page: the viser scene, its controls and the connection checks share the server
object and its lock; the redraw thread and the loop meet only in the ring buffers.
"""

from __future__ import annotations

import contextlib
import errno
import hmac
import http
import logging
import operator
import queue
import re
import secrets
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any
from urllib.parse import parse_qs, urlsplit

import numpy as np

from twin.errors import TwinConfigError, TwinError, brief
from twin.recording.foxglove import point_forces
from twin.resources import urdf_path
from twin.rig_geometry import TCP_OFFSET_M, pad_in_tool
from twin.validate import is_loopback_host

__all__ = [
    "FIELD_SCALE_N",
    "Dashboard",
    "DashboardStartError",
    "colorbar_rgb",
    "heatmap_rgb",
    "tangential_segments",
]

log = logging.getLogger(__name__)
HISTORY_S = 20.0

#: titles of the panels, in the order they appear (the browser tests look them up by these)
PANELS = (
    "status",
    "cf (contact coefficient)",
    "friction estimate mu",
    "particle histogram",
    "gripper width [mm] (red: the catch reflex)",
    "normal and tangential force [N]",
    "force field (left | right) [N]",
)


#: the heat maps' fixed scale: |f| per taxel [N] at the top of the colormap (more saturates). A 3 N
#: grip over about a hundred loaded taxels puts 0.03 N on each, a firm one a few times that.
FIELD_SCALE_N = 0.1
#: the 3D view's tangential arrows: length per newton of f_t at a taxel [m/N], and the least f_t drawn [N]
TANGENTIAL_ARROW_M_PER_N = 0.4
TANGENTIAL_ARROW_MIN_N = 0.002
_VIRIDIS: np.ndarray | None = None


def _viridis() -> np.ndarray:
    """matplotlib's viridis (perceptually uniform, readable in grey and by the colour-blind), 256 x 3."""
    global _VIRIDIS
    if _VIRIDIS is None:
        from matplotlib import colormaps

        _VIRIDIS = (colormaps["viridis"](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)
    return _VIRIDIS


def heatmap_rgb(values: np.ndarray, vmax: float = FIELD_SCALE_N, *, scale: int = 8) -> np.ndarray:
    """A 20 x 20 field as an RGB uint8 image on viridis from 0 to ``vmax`` (a fixed scale, so colours
    mean the same force in every frame), upscaled."""
    v = np.clip(np.asarray(values, dtype=float) / max(vmax, 1e-9), 0.0, 1.0)
    img = _viridis()[np.round(v * 255).astype(int)]
    return np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)


def colorbar_rgb(width: int = 160, height: int = 10) -> np.ndarray:
    """The heat maps' legend: the colormap from 0 (left) to the scale (right)."""
    row = _viridis()[np.round(np.linspace(0.0, 255.0, width)).astype(int)]
    return np.repeat(row[None, :, :], height, axis=0)


def _rotvec_to_wxyz(rv: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(rv))
    if th < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    ax = rv / th
    return np.array([np.cos(th / 2), *(np.sin(th / 2) * ax)])


def _rotvec_to_matrix(rv: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(rv))
    if th < 1e-12:
        return np.eye(3)
    k = rv / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


class DashboardStartError(TwinError, RuntimeError):
    """viser's server did not come up, or came up without the dashboard's connection checks."""


class Dashboard:
    """A viser server fed from loop snapshots.

    ``host`` other than loopback prints a warning and needs a token: ``token=None`` then makes one
    (``secrets.token_urlsafe(16)``); an explicit ``token`` is enforced on loopback too. :attr:`url`
    carries it. ``port`` 0 takes an ephemeral port; a busy one is skipped upwards (viser's
    behaviour); one that cannot be listened on at all raises :class:`~twin.errors.TwinConfigError`.
    """

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        read_only: bool = False,
        rate_hz: float = 15.0,
        estimators: tuple[str, ...] = ("paper",),
        show_3d: bool = True,
        token: str | None = None,
    ) -> None:
        import viser

        self._viser = viser
        port = _check_port(port)
        self.token: str | None = _resolve_token(host, token)
        if not is_loopback_host(host):
            print(
                f"WARNING: the dashboard listens on {host}: anyone who can reach this address and has "
                f"its URL (it carries the token) can {'watch' if read_only else 'watch and control'} "
                "the robot, and the connection is plain http (the token can be read on the network). "
                "Use --read-only on shared networks.",
                flush=True,
            )
        self.read_only = read_only
        self.commands: queue.Queue[tuple[str, Any]] = queue.Queue()
        _check_bindable(host, port)
        self._gate = _Gate(token=self.token)
        self.server = _start_viser(viser, host, port, self._gate)
        self.host = host
        self.port = self.server.get_port()
        self.rate_hz = rate_hz
        self._lock = threading.Lock()
        self._latest: Any = None
        n = int(HISTORY_S * 30)
        self._hist: dict[str, deque[float]] = {
            k: deque(maxlen=n)
            for k in (
                "t", "cf", "mu", "lo", "hi", "mu_true", "width", "width_cmd", "catch", "fn", "ft", "tick_ms",
            )
        }
        self._dirty = False
        self.frames_drawn = 0
        self._stop = threading.Event()
        self._estimators = estimators
        self._show_3d = show_3d
        self._build_gui()
        self._thread = threading.Thread(target=self._render_loop, name="dashboard", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host = "localhost" if is_loopback_host(self.host) else self.host
        if ":" in host:
            host = f"[{host}]"
        base = f"http://{host}:{self.port}"
        return f"{base}/?token={self.token}" if self.token is not None else base

    @property
    def refused_connections(self) -> int:
        """How many requests were answered 403 (foreign Origin, missing or wrong token, ...)."""
        return self._gate.refused

    @property
    def refusals(self) -> dict[str, int]:
        """:attr:`refused_connections` by reason."""
        with self._gate.lock:
            return dict(self._gate.by_reason)

    # -- producer side (the control loop) --------------------------------------------------------
    def publish(self, snap: Any) -> None:
        """Called once per tick by the runner: O(1), never blocks on the browser."""
        est = snap.estimate
        truth = snap.truth
        c = snap.contact
        with self._lock:
            h = self._hist
            h["t"].append(snap.time_s)
            h["cf"].append(np.nan if snap.output.cf is None else snap.output.cf)
            h["mu"].append(np.nan if est is None else est.mean)
            h["lo"].append(np.nan if est is None else est.ci_low)
            h["hi"].append(np.nan if est is None else est.ci_high)
            h["mu_true"].append(np.nan if truth is None else float(getattr(truth, "mu", np.nan)))
            h["width"].append(snap.observation.gripper.width_mm)
            h["width_cmd"].append(snap.output.command.width_mm)
            # the catch reflex's events (a slide or a load the slip cue saw, the hold after it) as marks
            caught = any(str(e).startswith("catch") for e in snap.events)
            h["catch"].append(snap.output.command.width_mm if caught else np.nan)
            h["fn"].append(np.nan if c is None else c.normal_force_n)
            h["ft"].append(np.nan if c is None else c.tangential_force_n)
            h["tick_ms"].append(snap.tick_compute_s * 1e3)
            self._latest = snap
            self._dirty = True

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        with contextlib.redirect_stdout(sys.stderr):  # viser says "Server stopped" with print
            self.server.stop()

    # -- GUI -------------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        viser = self._viser
        s = self.server
        gui = s.gui
        s.gui.configure_theme(control_width="large")
        self.status = gui.add_markdown("**status**: waiting for the first tick")
        if not self.read_only:
            with gui.add_folder("controls"):
                start = gui.add_button("start")
                stop = gui.add_button("stop")
                reset = gui.add_button("reset")
                self.cf_target = gui.add_number("cf_target", initial_value=0.25, min=0.05, max=0.9, step=0.01)
                self.kp = gui.add_number(
                    "K_p [mm per unit cf]", initial_value=2.0, min=0.1, max=20.0, step=0.1
                )
                self.estimator = gui.add_dropdown(
                    "estimator (on start/reset)", options=self._estimators, initial_value=self._estimators[0]
                )
            start.on_click(lambda _: self.commands.put(("start", None)))
            stop.on_click(lambda _: self.commands.put(("stop", None)))
            reset.on_click(lambda _: self.commands.put(("reset", None)))
            self.cf_target.on_update(lambda _: self.commands.put(("cf_target", float(self.cf_target.value))))
            self.kp.on_update(lambda _: self.commands.put(("kp_mm", float(self.kp.value))))
            self.estimator.on_update(lambda _: self.commands.put(("estimator", str(self.estimator.value))))
        U = viser.uplot
        x_secs = {"x": U.Scale(time=False, auto=True)}  # seconds from the start, not a date
        z2 = np.zeros(2)
        xs = np.array([0.0, 1.0])
        self.plot_cf = gui.add_uplot(
            data=(xs, z2, z2, z2, z2),
            series=(
                U.Series(label="t [s]"),
                U.Series(label="cf", stroke="#1f77b4", width=2),
                U.Series(label="target", stroke="#2ca02c", dash=[6, 4]),
                U.Series(label="target - delta", stroke="#98df8a"),
                U.Series(label="target + delta", stroke="#98df8a"),
            ),
            bands=(U.Band(series=(4, 3), fill="rgba(44,160,44,0.15)"),),
            scales={**x_secs, "y": U.Scale(range=(0.0, 1.0))},
            title=PANELS[1],
            aspect=2.2,
        )
        self.plot_mu = gui.add_uplot(
            data=(xs, z2, z2, z2, z2),
            series=(
                U.Series(label="t [s]"),
                U.Series(label="mu_hat", stroke="#d62728", width=2),
                U.Series(label="90% low", stroke="#ff9896"),
                U.Series(label="90% high", stroke="#ff9896"),
                U.Series(label="true mu", stroke="#111111", dash=[4, 4]),
            ),
            bands=(U.Band(series=(3, 2), fill="rgba(214,39,40,0.15)"),),
            scales=x_secs,
            title=PANELS[2],
            aspect=2.2,
        )
        self.plot_hist = gui.add_uplot(
            data=(xs, z2),
            series=(
                U.Series(label="mu"),
                U.Series(label="posterior mass", stroke="#9467bd", fill="rgba(148,103,189,0.3)"),
            ),
            scales=x_secs,
            title=PANELS[3],
            aspect=2.2,
        )
        self.plot_width = gui.add_uplot(
            data=(xs, z2, z2, z2),
            series=(
                U.Series(label="t [s]"),
                U.Series(label="width", stroke="#17becf", width=2),
                U.Series(label="command", stroke="#7f7f7f", dash=[4, 4]),
                U.Series(
                    label="catch",
                    stroke="#d62728",
                    width=0,
                    points=U.Series_Points(show=True, size=7, fill="#d62728"),
                ),
            ),
            scales=x_secs,
            title=PANELS[4],
            aspect=2.2,
        )
        self.plot_force = gui.add_uplot(
            data=(xs, z2, z2),
            series=(
                U.Series(label="t [s]"),
                U.Series(label="F_n", stroke="#ff7f0e", width=2),
                U.Series(label="F_t", stroke="#8c564b", width=2),
            ),
            scales=x_secs,
            title=PANELS[5],
            aspect=2.2,
        )
        gui.add_markdown(f"**{PANELS[6]}**")
        blank = heatmap_rgb(np.zeros((20, 20)))
        self.field_left = gui.add_image(blank, label="left pad |f|", format="png")
        self.field_right = gui.add_image(blank, label="right pad |f|", format="png")
        gui.add_image(colorbar_rgb(), label="|f| per taxel", format="png")
        scale = f"0 N &rarr; {FIELD_SCALE_N / 2:g} N &rarr; {FIELD_SCALE_N:g} N per taxel"
        self.field_legend = gui.add_markdown(f"{scale} (fixed scale; more saturates)")
        if self._show_3d:
            self._build_scene()

    def _build_scene(self) -> None:
        s = self.server
        s.initial_camera.position = (1.3, -0.9, 0.8)
        s.initial_camera.look_at = (0.35, 0.0, 0.15)
        s.scene.add_grid("/ground", width=1.5, height=1.5, cell_size=0.1, position=(0.45, 0.0, -0.001))
        s.scene.add_box(
            "/table", dimensions=(0.6, 0.8, 0.02), position=(0.45, 0.0, -0.011), color=(180, 150, 110)
        )
        self.arm_urdf = None
        self.gripper_urdf = None
        try:
            from viser.extras import ViserUrdf

            self.arm_urdf = ViserUrdf(s, urdf_path("ur5e.urdf"), root_node_name="/arm")
            self.gripper_frame = s.scene.add_frame("/gripper", show_axes=False)
            self.gripper_urdf = ViserUrdf(s, urdf_path("gripper_2f85_tac3d.urdf"), root_node_name="/gripper")
        except Exception as e:  # yourdfpy missing or a URDF it cannot read: keep the rest of the page
            log.warning("3D rig not shown: %s", e)
        self.object_node: Any = None
        self._object_name: str | None = None

    def _ensure_object(self, snap: Any) -> None:
        name = getattr(snap, "object_name", None)
        if name is None or name == self._object_name:
            return
        from twin.objects import get_object

        spec = get_object(name)
        s = self.server.scene
        color = (80, 160, 220)
        if spec.shape == "sphere":
            self.object_node = s.add_icosphere("/object", radius=spec.size["radius_m"], color=color)
        elif spec.shape == "cylinder":
            self.object_node = s.add_cylinder(
                "/object", radius=spec.size["radius_m"], height=spec.size["height_m"], color=color
            )
        elif spec.shape == "box":
            he = spec.size["half_extents_m"]
            self.object_node = s.add_box("/object", dimensions=tuple(2 * x for x in he), color=color)
        else:
            ax = spec.size["semi_axes_m"]
            self.object_node = s.add_icosphere("/object", radius=1.0, color=color, scale=tuple(ax))
        self._object_name = name

    # -- consumer side (the render thread) -------------------------------------------------------
    def _render_loop(self) -> None:
        period = 1.0 / self.rate_hz
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                self._draw()
            except Exception:
                log.exception("dashboard redraw failed")
            self._stop.wait(max(0.0, period - (time.perf_counter() - t0)))

    def _draw(self) -> None:
        with self._lock:
            if not self._dirty or self._latest is None:
                return
            h = {k: np.array(v, dtype=float) for k, v in self._hist.items()}
            snap = self._latest
            self._dirty = False
        t = h["t"]
        if len(t) < 2:
            return
        tgt = np.full_like(t, snap.cf_target)
        d = snap.delta_cf
        with self.server.atomic():
            self.plot_cf.data = (t, h["cf"], tgt, tgt - d, tgt + d)
            self.plot_mu.data = (t, h["mu"], h["lo"], h["hi"], h["mu_true"])
            self.plot_width.data = (t, h["width"], h["width_cmd"], h["catch"])
            self.plot_force.data = (t, h["fn"], h["ft"])
            est = snap.estimate
            if est is not None:
                edges = est.bin_edges
                x = np.repeat(edges, 2)[1:-1]
                y = np.repeat(est.histogram, 2)
                self.plot_hist.data = (x, y)
            self._draw_status(snap, h)
            self._draw_fields(snap)
            if self._show_3d:
                self._draw_rig(snap)
        self.frames_drawn += 1

    def _draw_status(self, snap: Any, h: dict[str, np.ndarray]) -> None:
        est = snap.estimate
        cf = snap.output.cf
        truth = snap.truth
        mu_true = getattr(truth, "mu", None) if truth is not None else None
        lines = [
            f"**status** ({snap.object_name or 'run'})",
            f"**phase**: `{snap.phase}` &nbsp; **t** = {snap.time_s:.2f} s &nbsp; tick {snap.tick}",
            f"**mu_hat** = {est.mean:.3f} [{est.ci_low:.3f}, {est.ci_high:.3f}]" if est else "**mu_hat** = -",
            f"**true mu** = {mu_true:.3f}" if mu_true is not None else "",
            f"**cf** = {cf:.3f} (target {snap.cf_target:.2f} +- {snap.delta_cf:.2f})"
            if cf is not None
            else "**cf** = -",
            f"**width** = {snap.observation.gripper.width_mm:.1f} mm &nbsp; **F_n** = "
            + (f"{snap.contact.normal_force_n:.2f} N" if snap.contact is not None else "-"),
            f"**tick compute** median {np.nanmedian(h['tick_ms'][-300:]):.2f} ms",
        ]
        self.status.content = "  \n".join(x for x in lines if x)

    def _draw_fields(self, snap: Any) -> None:
        c = snap.contact
        if c is None:
            return
        fields = [np.hypot(s.point_normal_n, s.point_tangential_n) for s in c.sensors]
        imgs = [heatmap_rgb(f.reshape(20, 20)) for f in fields if f.size == 400]
        peaks = " / ".join(f"{float(f.max()):.3f}" for f in fields if f.size)
        self.field_legend.content = (
            f"0 N &rarr; {FIELD_SCALE_N / 2:g} N &rarr; {FIELD_SCALE_N:g} N per taxel (fixed scale); "
            f"peak now {peaks} N" + (" (saturated)" if any(f.max() > FIELD_SCALE_N for f in fields) else "")
        )
        if len(imgs) >= 1:
            self.field_left.image = imgs[0]
        if len(imgs) >= 2:
            self.field_right.image = imgs[1]

    def _draw_tangential(self, snap: Any) -> None:
        """Each pad's tangential field as arrows (line segments) on the pads in the 3D view."""
        obs = snap.observation
        for side, frame in enumerate(obs.tactile[:2]):
            seg = tangential_segments(frame, obs.arm.tcp_pose, side, obs.gripper.width_mm)
            if len(seg) == 0:
                seg = np.zeros((1, 2, 3)) + np.asarray(obs.arm.tcp_pose[:3], dtype=float)
            colors = np.broadcast_to(np.array([255, 127, 14], dtype=np.uint8), seg.shape).copy()
            self.server.scene.add_line_segments(
                f"/fields/{('left', 'right')[side]}", seg.astype(np.float32), colors, thickness=1.5,
                thickness_units="screen",
            )  # fmt: skip

    def _draw_rig(self, snap: Any) -> None:
        arm = snap.observation.arm
        if self.arm_urdf is not None:
            self.arm_urdf.update_cfg(np.asarray(arm.q, dtype=float))
        if self.gripper_urdf is not None:
            pose = np.asarray(arm.tcp_pose, dtype=float)
            R = _rotvec_to_matrix(pose[3:])
            self.gripper_frame.position = pose[:3] - TCP_OFFSET_M * R[:, 2]
            self.gripper_frame.wxyz = _rotvec_to_wxyz(pose[3:])
            half = snap.observation.gripper.width_mm / 2000.0
            self.gripper_urdf.update_cfg(np.array([half, half]))
        self._draw_tangential(snap)
        truth = snap.truth
        if truth is not None and hasattr(truth, "object_pos_m"):
            self._ensure_object(snap)
            if self.object_node is not None:
                self.object_node.position = tuple(truth.object_pos_m)


def tangential_segments(frame: Any, tcp_pose: Any, side: int, width_mm: float) -> np.ndarray:
    """The tangential force of each taxel of pad ``side`` as a line segment in the world (base) frame, from
    the taxel along f_t at ``TANGENTIAL_ARROW_M_PER_N``; taxels under ``TANGENTIAL_ARROW_MIN_N`` are
    left out. An (n, 2, 3) array."""
    pos, split = frame.get("3D_Positions"), point_forces(frame)
    if pos is None or split is None:
        return np.zeros((0, 2, 3))
    p = np.asarray(pos, dtype=float).reshape(-1, 3) * 1e-3
    ft = split[1]
    keep = np.linalg.norm(ft, axis=1) > TANGENTIAL_ARROW_MIN_N
    pose = np.asarray(tcp_pose, dtype=float)
    r_tcp = _rotvec_to_matrix(pose[3:])
    t_pad, r_pad = pad_in_tool(side, width_mm)
    r = r_tcp @ r_pad
    start = pose[:3] + (r_tcp @ t_pad) + p[keep] @ r.T
    end = start + TANGENTIAL_ARROW_M_PER_N * (ft[keep] @ r.T)
    return np.stack([start, end], axis=1)


def _is_loopback_name(name: str | None) -> bool:
    """A ``Host`` name that only ever means this machine: no DNS answer can re-point it."""
    if not name:
        return False
    return name == "localhost" or name.endswith(".localhost") or is_loopback_host(name)


# -- who may connect --------------------------------------------------------------------------------
TOKEN_RE = re.compile(r"[A-Za-z0-9._~-]{16,256}")  # safe unescaped in a URL query and a cookie value
COOKIE_PREFIX = "twin_dashboard_token_"  # + the port: cookies are per host, not per host:port
PORT_SCAN = 1000  # viser tries this many ports upwards from the requested one when it is busy
START_TIMEOUT_S = 30.0
_DEFAULT_PORT = {"http": 80, "https": 443}


def _check_port(port: Any) -> int:
    try:
        if isinstance(port, bool):
            raise TypeError
        p = operator.index(port)
    except TypeError:
        p = None
    if p is None or not 0 <= p <= 65535:
        raise TwinConfigError(f"dashboard port must be 0..65535, got {brief(port, limit=40)}")
    return p


def _resolve_token(host: str, token: str | None) -> str | None:
    """The token the dashboard enforces: ``token`` itself, checked; a fresh one beyond loopback."""
    if token is None:
        return None if is_loopback_host(host) else secrets.token_urlsafe(16)
    if not isinstance(token, str) or not TOKEN_RE.fullmatch(token):
        got = f"{len(token)} characters" if isinstance(token, str) else f"a {type(token).__name__}"
        # the value itself is not shown: it is meant to be a secret
        raise TwinConfigError(f"dashboard token must be 16..256 characters of A-Z a-z 0-9 . _ ~ -, got {got}")
    return token


def _check_bindable(host: str, port: int) -> None:
    """Raise :class:`TwinConfigError` unless viser will find a port to listen on.

    viser skips a port it cannot bind and tries the next, up to ``PORT_SCAN`` of them, and never
    reports failure: past 65535 its server thread dies, after the last try it just ends, and
    either way its constructor waits forever. So the same search is done here first, binding
    the way asyncio's ``create_server`` does (every address ``host`` resolves to,
    ``SO_REUSEADDR``), and any error other than a busy port (an address not on this machine, a
    name that does not resolve, a privileged port) is reported as it is.
    """
    last = port if port == 0 else min(port + PORT_SCAN - 1, 65535)
    for p in range(port, last + 1):
        try:
            _try_bind(host, p)
            return
        except OSError as e:
            if e.errno != errno.EADDRINUSE:
                raise TwinConfigError(
                    f"dashboard cannot listen on {host[:60]}:{p}: {e.strerror or e}"
                ) from None
    raise TwinConfigError(f"dashboard cannot listen on {host[:60]}: ports {port}..{last} are all in use")


def _try_bind(host: str, port: int) -> None:
    infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    for family, type_, proto, _, addr in dict.fromkeys(infos):
        try:
            s = socket.socket(family, type_, proto)
        except OSError:  # a family this machine lacks (no IPv6): asyncio skips it too
            continue
        with s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if family == socket.AF_INET6 and hasattr(socket, "IPPROTO_IPV6"):
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            s.bind(addr)


def _same_origin(origin: str, host: str) -> bool:
    """Whether ``origin`` (an ``Origin`` header) names the host:port of ``host`` (a ``Host`` header)."""
    try:
        o = urlsplit(origin)
        h = urlsplit("//" + host)
        if o.scheme not in _DEFAULT_PORT or not o.hostname or o.path or o.query or o.fragment:
            return False
        if o.username is not None or h.username is not None or h.path or h.query or h.fragment:
            return False
        default = _DEFAULT_PORT[o.scheme]
        o_port = default if o.port is None else o.port
        h_port = default if h.port is None else h.port
    except ValueError:  # a port that is not a number or out of range
        return False
    return o.hostname == h.hostname and o_port == h_port


class _Gate:
    """The dashboard's checks on each HTTP request viser's server receives (see the module's
    docstring), and the count of refusals. Runs on viser's event-loop thread."""

    def __init__(self, *, token: str | None) -> None:
        self.token = token
        self.hooked = False  # set once viser's server has been built with :meth:`wrap`
        self.refused = 0
        self.by_reason: dict[str, int] = {}
        self.lock = threading.Lock()

    def wrap(self, inner: Callable[[Any, Any], Any] | None) -> Callable[[Any, Any], Any]:
        """A ``process_request`` for ``websockets.asyncio.server.serve``: viser's own (``inner``:
        a file for a page request, ``None`` to go on with the websocket handshake), refused with
        403 where the checks say so."""

        def process_request(connection: Any, request: Any) -> Any:
            response = inner(connection, request) if inner is not None else None
            port = int(connection.local_address[1])
            if response is None:  # what viser hands on to the websocket handshake
                reason, detail = self._check_upgrade(request, port)
            else:
                reason, detail = self._check_page(request, port)
            if reason is not None:
                self._refuse(reason, detail)
                return connection.respond(http.HTTPStatus.FORBIDDEN, f"refused: {reason}\n")
            if response is not None and self.token is not None and self._has_token(_query_tokens(request)):
                response.headers["Set-Cookie"] = (
                    f"{COOKIE_PREFIX}{port}={self.token}; Path=/; HttpOnly; SameSite=Strict"
                )
            return response

        return process_request

    def _check_upgrade(self, request: Any, port: int) -> tuple[str | None, str]:
        hosts = request.headers.get_all("Host")
        origins = request.headers.get_all("Origin")
        if len(hosts) != 1:
            return "not exactly one Host header", ""
        if len(origins) > 1:
            return "more than one Origin header", ""
        if origins and not _same_origin(origins[0], hosts[0]):
            return "Origin is not the dashboard's own origin", f"Origin {brief(origins[0])}"
        if self.token is not None:
            if not self._has_token([*_query_tokens(request), *_cookie_tokens(request, port)]):
                return "missing or wrong token", ""
        elif not _is_loopback_name(_hostname(hosts[0])):
            return "Host is not a loopback name (DNS rebinding?)", f"Host {brief(hosts[0])}"
        return None, ""

    def _check_page(self, request: Any, port: int) -> tuple[str | None, str]:
        if self.token is None:
            return None, ""
        if self._has_token([*_query_tokens(request), *_cookie_tokens(request, port)]):
            return None, ""
        return "page request without the token (open the URL the dashboard printed)", ""

    def _has_token(self, presented: list[str]) -> bool:
        assert self.token is not None
        want = self.token.encode()
        return any(hmac.compare_digest(t.encode("utf-8", "backslashreplace"), want) for t in presented[:8])

    def _refuse(self, reason: str, detail: str) -> None:
        with self.lock:
            self.refused += 1
            first = reason not in self.by_reason
            self.by_reason[reason] = self.by_reason.get(reason, 0) + 1
        if first:
            log.warning(
                "dashboard refused a connection: %s%s; further refusals for this reason are only "
                "counted (Dashboard.refused_connections)",
                reason,
                f" ({detail})" if detail else "",
            )


def _hostname(host: str) -> str | None:
    try:
        return urlsplit("//" + host).hostname
    except ValueError:
        return None


def _query_tokens(request: Any) -> list[str]:
    try:
        return parse_qs(urlsplit(request.path).query, max_num_fields=16).get("token", [])
    except ValueError:  # too many fields
        return []


def _cookie_tokens(request: Any, port: int) -> list[str]:
    name = f"{COOKIE_PREFIX}{port}"
    out = []
    for header in request.headers.get_all("Cookie"):
        for part in header.split(";"):
            key, sep, value = part.strip().partition("=")
            if sep and key == name:
                out.append(value)
    return out


_START_LOCK = threading.Lock()


def _start_viser(viser: Any, host: str, port: int, gate: _Gate) -> Any:
    """A started ``viser.ViserServer`` whose requests all pass through ``gate`` first.

    viser (1.1) builds its server in its own thread with ``websockets.asyncio.server.serve(
    handler, host, port, process_request=<its file server>, ...)`` and takes no hook for it. So
    while this server starts, ``websockets.asyncio.server.serve`` is replaced by a function that
    passes ``process_request=gate.wrap(<viser's>)`` on when the call comes from viser's
    ``_infra`` module for this ``host``, and hands every other call on untouched; it is put back
    before this returns. Dashboards start one at a time (a lock). If the call never came
    (``gate.hooked`` unset) an upgrade moved it, and this raises rather than serve unchecked.

    viser's constructor waits for its server thread without a timeout, which never comes back
    when that thread dies before listening; so it is built on a helper thread, and this raises
    :class:`DashboardStartError` once viser's server thread has ended or after
    ``START_TIMEOUT_S``.
    """
    import websockets.asyncio.server as ws_server
    from viser.infra import _infra

    where = f"viser {getattr(viser, '__version__', '?')}, websockets {_websockets_version()}"
    real_serve = getattr(ws_server, "serve", None)
    seen_by_viser = getattr(getattr(getattr(_infra, "websockets", None), "asyncio", None), "server", None)
    if real_serve is None or seen_by_viser is not ws_server:
        raise DashboardStartError(
            f"the dashboard cannot put its connection checks in front of viser's server ({where}): "
            "viser no longer reaches websockets.asyncio.server.serve"
        )
    server_thread: list[threading.Thread] = []

    def serve(handler: Any, *args: Any, **kwargs: Any) -> Any:
        ours = getattr(handler, "__module__", None) == _infra.__name__ and (args[:1] or [None])[0] == host
        if ours and "process_request" in kwargs:
            kwargs["process_request"] = gate.wrap(kwargs["process_request"])
            gate.hooked = True
            server_thread.append(threading.current_thread())
        return real_serve(handler, *args, **kwargs)

    box: dict[str, Any] = {}
    box_lock = threading.Lock()

    def build() -> None:
        try:
            # viser prints its address panel with rich.print whatever verbose says: on stderr, so that
            # stdout carries the command's summary alone (rich resolves sys.stdout when it prints)
            with contextlib.redirect_stdout(sys.stderr):
                server = viser.ViserServer(host=host, port=port, verbose=False)
        except BaseException as e:  # handed to the constructing thread
            with box_lock:
                box["error"] = e
            return
        with box_lock:
            if box.get("abandoned"):
                with contextlib.redirect_stdout(sys.stderr):
                    server.stop()
                return
            box["server"] = server

    with _START_LOCK:
        ws_server.serve = serve  # type: ignore[misc,assignment]
        try:
            builder = threading.Thread(target=build, name="dashboard-start", daemon=True)
            builder.start()
            deadline = time.monotonic() + START_TIMEOUT_S
            failure = None
            while builder.is_alive() and failure is None:
                builder.join(0.05)
                if builder.is_alive() and server_thread and not server_thread[-1].is_alive():
                    failure = f"viser's server thread ended before it was listening on {host}:{port}"
                elif time.monotonic() > deadline:
                    failure = f"viser's server did not start within {START_TIMEOUT_S:.0f} s on {host}:{port}"
            with box_lock:  # before ``serve`` is put back: a server that still comes up is stopped
                abandoned = box["abandoned"] = "server" not in box and "error" not in box
        finally:
            ws_server.serve = real_serve  # type: ignore[misc]
    if abandoned:
        raise DashboardStartError(f"{failure} (see the error printed above, if any)")
    if "error" in box:
        raise box["error"]
    server = box["server"]
    if not gate.hooked:
        with contextlib.redirect_stdout(sys.stderr):
            server.stop()
        raise DashboardStartError(
            f"the dashboard cannot put its connection checks in front of viser's server ({where}): "
            "viser no longer passes its request handler to websockets.asyncio.server.serve"
        )
    return server


def _websockets_version() -> str:
    try:
        import websockets

        return str(websockets.__version__)
    except Exception:
        return "?"
