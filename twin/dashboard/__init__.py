"""Live dashboard in the browser (viser): the particle histogram, the cf trace with its target band,
the gripper width, normal and tangential force, mu_hat with its credible band (and the true mu on
the twin), the current phase, each sensor's force field as a heat map, and the rig in 3D from the
URDFs.

The runner hands every tick's :class:`~twin.runner.Snapshot` to :meth:`Dashboard.publish`, which
only appends to ring buffers under a lock and returns: it never blocks the control loop. A
separate thread redraws at ``rate_hz`` (15 Hz by default). Operator controls (start, stop,
reset, cf_target, K_p, estimator) are put on :attr:`Dashboard.commands`, a thread-safe queue
the runner drains at the start of each tick.
"""

from __future__ import annotations

import ipaddress
import logging
import queue
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Dashboard", "heatmap_rgb"]

log = logging.getLogger(__name__)
URDF_DIR = Path(__file__).resolve().parents[2] / "urdf"
TCP_OFFSET_M = 0.15  # flange -> pad centre along the tool z axis (urdf/gripper_2f85_tac3d.urdf)
HISTORY_S = 20.0

#: titles of the panels, in the order they appear (the browser tests look them up by these)
PANELS = (
    "status",
    "cf (contact coefficient)",
    "friction estimate mu",
    "particle histogram",
    "gripper width [mm]",
    "normal and tangential force [N]",
    "force field (left | right) [N]",
)


def heatmap_rgb(values: np.ndarray, vmax: float, *, scale: int = 8) -> np.ndarray:
    """A 20 x 20 field as an RGB uint8 image (black -> red -> yellow -> white), upscaled."""
    v = np.clip(np.asarray(values, dtype=float) / max(vmax, 1e-9), 0.0, 1.0)
    r = np.clip(3 * v, 0, 1)
    g = np.clip(3 * v - 1, 0, 1)
    b = np.clip(3 * v - 2, 0, 1)
    img = (np.stack([r, g, b], axis=-1) * 255).astype(np.uint8)
    return np.repeat(np.repeat(img, scale, axis=0), scale, axis=1)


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


class Dashboard:
    """A viser server fed from loop snapshots. ``host`` other than loopback prints a warning."""

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        read_only: bool = False,
        rate_hz: float = 15.0,
        estimators: tuple[str, ...] = ("paper",),
        show_3d: bool = True,
    ) -> None:
        import viser

        self._viser = viser
        if not _is_loopback(host):
            print(
                f"WARNING: the dashboard listens on {host}: anyone who can reach this address can "
                f"{'watch' if read_only else 'watch and control'} the robot. "
                "Use --read-only on shared networks.",
                flush=True,
            )
        self.read_only = read_only
        self.commands: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.host = host
        self.port = self.server.get_port()
        self.rate_hz = rate_hz
        self._lock = threading.Lock()
        self._latest: Any = None
        n = int(HISTORY_S * 30)
        self._hist: dict[str, deque[float]] = {
            k: deque(maxlen=n)
            for k in ("t", "cf", "mu", "lo", "hi", "mu_true", "width", "width_cmd", "fn", "ft", "tick_ms")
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
        host = "localhost" if _is_loopback(self.host) else self.host
        return f"http://{host}:{self.port}"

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
            h["fn"].append(np.nan if c is None else c.normal_force_n)
            h["ft"].append(np.nan if c is None else c.tangential_force_n)
            h["tick_ms"].append(snap.tick_compute_s * 1e3)
            self._latest = snap
            self._dirty = True

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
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
            data=(xs, z2, z2),
            series=(
                U.Series(label="t [s]"),
                U.Series(label="width", stroke="#17becf", width=2),
                U.Series(label="command", stroke="#7f7f7f", dash=[4, 4]),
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
        blank = heatmap_rgb(np.zeros((20, 20)), 1.0)
        self.field_left = gui.add_image(blank, label="left pad |f|", format="png")
        self.field_right = gui.add_image(blank, label="right pad |f|", format="png")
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

            self.arm_urdf = ViserUrdf(s, URDF_DIR / "ur5e.urdf", root_node_name="/arm")
            self.gripper_frame = s.scene.add_frame("/gripper", show_axes=False)
            self.gripper_urdf = ViserUrdf(s, URDF_DIR / "gripper_2f85_tac3d.urdf", root_node_name="/gripper")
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
            self.plot_width.data = (t, h["width"], h["width_cmd"])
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
        vmax = max(float(max(f.max() for f in fields)), 0.01)
        imgs = [heatmap_rgb(f.reshape(20, 20), vmax) for f in fields if f.size == 400]
        if len(imgs) >= 1:
            self.field_left.image = imgs[0]
        if len(imgs) >= 2:
            self.field_right.image = imgs[1]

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
        truth = snap.truth
        if truth is not None and hasattr(truth, "object_pos_m"):
            self._ensure_object(snap)
            if self.object_node is not None:
                self.object_node.position = tuple(truth.object_pos_m)


def _is_loopback(host: str) -> bool:
    if host in ("localhost", ""):
        return host == "localhost"
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
