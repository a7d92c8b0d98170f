"""SimBackend: the PyBullet twin behind the backend interface, registered as ``"sim"``.

Construct and drive::

    from twin.backend import make_backend, Command, GripperRequest, ArmMotion
    be = make_backend("sim")
    be.configure({"object": "cup", "mu": {"schedule": [[0, 0.8], [5, 0.8], [8, 0.5]]}, "seed": 0})
    be.activate()
    obs = be.read()                    # advances the physics to the next 30 Hz tactile frame
    be.write(Command(gripper=GripperRequest(POS=200, SPE=50, FOR=0)))
    truth = be.ground_truth()          # never in the Observation

Config keys (all optional): :class:`SimConfig`, one field per key with its type, bounds, unit and
doc line; docs/twin.md lists them. A ``rng`` (a ``numpy.random.Generator``) may be passed instead
of ``seed`` from code.

One module for the twin backend and its config: the config's keys are read by the configure, step
and read paths of the same class.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Annotated, Any, Literal

import msgspec
import numpy as np
from msgspec import Meta
from numpy.typing import NDArray

from controllers.robotiq_units import STROKE_MM
from twin.backend import (
    ArmMotion,
    ArmState,
    BackendBase,
    Command,
    GripperState,
    GroundTruth,
    LifecycleState,
    Observation,
    TactileFrame,
    at_sensor_precision,
    register_backend,
)
from twin.config import Section, meta, parse
from twin.errors import BackendStateError, TwinConfigError, brief
from twin.objects import ObjectSpec, Schedule, ScheduleSpec, get_object, load_catalogue, parse_schedule
from twin.rig_geometry import HOME_Q, R_TOOL_PAD, TCP_OFFSET_M
from twin.sim import direct
from twin.sim.kinematics import GripperServo, TcpTrajectory
from twin.sim.patch import (
    LINEAR_MAX_REL_RATE_RAD_S,
    LINEAR_MAX_REL_SPEED_M_S,
    ObjectGeometry,
    PadParams,
    PatchModel,
    compile_kernel,
)
from twin.sim.world import GRAVITY_M_S2, TABLE_CENTRE_XY_M, SimWorld
from twin.validate import key_names

__all__ = ["SENSOR_SERIALS", "GroundTruth", "SimBackend"]

F64 = NDArray[np.float64]
SENSOR_SERIALS = ("AD2-0001L", "AD2-0002R")
_GRAVITY = np.array([0.0, 0.0, -GRAVITY_M_S2])
#: sensor-to-gripper rotations (columns: sensor x, y, z in the gripper frame); gripper y = closing axis
_R_PAD_G = R_TOOL_PAD  # the gripper frame G is the tool frame
_SIDE_SIGN = np.array([1.0, -1.0])  # left finger at +y_G


#: per-point force noise of the twin's sensors [N per component]: a vision-based sensor's
#: displacement resolution (a few um) times the elastomer's per-point stiffness (0.1-0.2 N/mm)
#: is of this order; the controllers' defaults (the contact-area mask at 4 sigma, the field
#: model's point_noise_n) assume the same value
DEFAULT_SENSOR_NOISE_N = 0.0005


class SimConfig(Section, frozen=True):
    """The twin's configuration (the ``sim`` backend's keys)."""

    object: Annotated[str, meta("catalogue name of the object")] = "cup"
    catalogue: Annotated[str | None, meta("another catalogue YAML file")] = None
    mu: Annotated[
        float | ScheduleSpec | None, meta("friction: a number or a schedule (overrides the catalogue)")
    ] = None
    mass_kg: Annotated[float | ScheduleSpec | None, meta("mass: a number or a schedule", "kg")] = None
    compliance_mm_per_n: Annotated[
        Annotated[float, Meta(ge=0)] | None,
        meta("object surface compliance per point (overrides the catalogue)", "mm/N"),
    ] = None
    sensor_noise_n: Annotated[float, meta("Gaussian sigma per point force component", "N", ge=0)] = (
        DEFAULT_SENSOR_NOISE_N
    )
    displacement_noise_mm: Annotated[float, meta("Gaussian sigma per displacement component", "mm", ge=0)] = (
        0.001
    )
    seed: Annotated[int, meta("seed of the twin's numpy.random.Generator", ge=0)] = 0
    physics_hz: Annotated[float, meta("physics rate", "Hz", gt=0, le=100_000)] = 240.0
    frame_hz: Annotated[float, meta("tactile frame clock, independent of the physics rate", "Hz", gt=0)] = (
        30.0
    )
    read_advances: Annotated[
        Literal["frame", "none"],
        meta(
            "frame: read() runs the physics until a new frame is out (as the rig's loop waits for the "
            "sensor); none: read() does not advance (call SimBackend.step)"
        ),
    ] = "frame"
    object_xy_m: Annotated[tuple[float, float], meta("object position on the table", "m")] = TABLE_CENTRE_XY_M
    object_yaw_rad: Annotated[float, meta("object yaw on the table", "rad")] = 0.0
    tcp_start_pose: Annotated[
        tuple[float, float, float, float, float, float] | None,
        meta("[x, y, z, rx, ry, rz]; default: pointing down, pads level with the object's centre"),
    ] = None
    gripper_start_width_mm: Annotated[float, meta("opening at start", "mm", ge=0, le=STROKE_MM)] = STROKE_MM
    table_mu: Annotated[float, meta("object-table friction", ge=0)] = 0.5
    pad: Annotated[dict[str, float], meta("PadParams fields of the tactile pads (twin.sim.patch)")] = (
        msgspec.field(default_factory=dict)
    )
    implicit: Annotated[bool, meta("implicit patch/object integration")] = True
    multirate: Annotated[
        bool,
        meta(
            "between full per-point steps, one step on the last linearisation when the object is nearly at "
            "rest in the grip and no frame is due (the per-point model then runs at half the physics rate)"
        ),
    ] = True
    tactile_kernel: Annotated[
        Literal["numba", "numpy"],
        meta(
            "the patch model's per-point step: numba (compiled) or numpy (the reference it is tested "
            "against, a few times slower)"
        ),
    ] = "numba"
    direct_steps: Annotated[
        bool,
        meta(
            "run the steps between frames in which only the object and the fingers move in one compiled "
            "call through PyBullet's C API (Linux; the same results as the Python API's path, which "
            "serves otherwise)"
        ),
    ] = True
    update_arm_ik: Annotated[bool, meta("compute ArmState.q by IK on every read")] = True
    gui: Annotated[bool, meta("PyBullet's GUI instead of DIRECT")] = False

    def __post_init__(self) -> None:
        if self.frame_hz > self.physics_hz:
            raise ValueError(f"frame_hz: ({self.frame_hz}) must not exceed physics_hz ({self.physics_hz})")
        known = {f.name for f in fields(PadParams)}
        unknown = set(self.pad) - known
        if unknown:
            raise ValueError(f"pad: unknown key(s) {key_names(unknown)}; known: {', '.join(sorted(known))}")


def _config_value(v: Any) -> Any:
    """A schedule given from code (a :class:`Schedule`) in its YAML form; anything else as it is."""
    if isinstance(v, Schedule):
        return {"schedule": [[t, x] for t, x in zip(v.times_s, v.values, strict=True)]}
    if isinstance(v, np.floating | np.integer):
        return v.item()
    return v


def _vec3(v: Any) -> tuple[float, float, float]:
    x, y, z = v.tolist() if isinstance(v, np.ndarray) else map(float, v)
    return (x, y, z)


def _vec6(v: Any) -> tuple[float, float, float, float, float, float]:
    a, b, c, d, e, f = map(float, v)
    return (a, b, c, d, e, f)


@register_backend("sim")
class SimBackend(BackendBase):
    """The PyBullet twin. See the module docstring for config keys."""

    def __init__(self, name: str = "sim") -> None:
        super().__init__(name=name, state=LifecycleState.UNCONFIGURED)
        self._world: SimWorld | None = None
        self._configured = 0  # how often configured: the truth cache's generation

    # -- lifecycle hooks ----------------------------------------------------------------------------
    def _on_configure(self, config: dict[str, Any]) -> None:
        raw = {k: _config_value(v) for k, v in config.items() if k != "rng"}
        c = parse(SimConfig, raw, "sim config")
        cat = load_catalogue(c.catalogue) if c.catalogue is not None else None
        spec = get_object(c.object, catalogue=cat, mu=c.mu, mass_kg=c.mass_kg)
        compliance = c.compliance_mm_per_n if c.compliance_mm_per_n is not None else spec.compliance_mm_per_n
        self.physics_hz = c.physics_hz
        self.frame_hz = c.frame_hz
        self.sensor_noise_n = c.sensor_noise_n
        self.displacement_noise_mm = c.displacement_noise_mm
        if "rng" in config:
            if not isinstance(config["rng"], np.random.Generator):
                raise TwinConfigError("rng must be a numpy.random.Generator")
            self._rng = config["rng"]
        else:
            self._rng = np.random.default_rng(c.seed)
        self.read_advances = c.read_advances
        self.pad = PadParams(**c.pad)  # type: ignore[arg-type]  # its own fields, checked above
        self.implicit = c.implicit
        self.multirate = c.multirate and self.implicit
        self.update_arm_ik = c.update_arm_ik
        xy = c.object_xy_m
        yaw = c.object_yaw_rad
        table_mu = c.table_mu
        width0 = c.gripper_start_width_mm
        start = c.tcp_start_pose or (xy[0], xy[1], spec.half_extent_z_m, math.pi, 0.0, 0.0)

        self.spec: ObjectSpec = spec
        self._mu: Schedule = spec.mu
        self._mass: Schedule = spec.mass_kg
        if self._world is not None and self._world.gui == c.gui:
            # configured again: the same pybullet client, with the new object (SimWorld.reset)
            self._world.reset(
                spec, physics_hz=self.physics_hz, object_xy_m=xy, object_yaw_rad=yaw, table_mu=table_mu
            )
        else:
            if self._world is not None:
                self._world.close()
            self._world = SimWorld(
                spec,
                physics_hz=self.physics_hz,
                object_xy_m=xy,
                object_yaw_rad=yaw,
                table_mu=table_mu,
                gui=c.gui,
            )
        if c.tactile_kernel == "numba":
            compile_kernel()  # here, not in the first steps of a run
        self._direct: tuple[NDArray[np.int64], int] | None = None  # (C API addresses, client handle)
        # the compiled steps serve the compiled kernel's implicit steps, headless
        if c.direct_steps and c.tactile_kernel == "numba" and self.implicit and not c.gui:
            api, handle = direct.c_api(), direct.client_handle(self._world.cid, self._world.object)
            if api is not None and handle is not None:
                self._direct = (api, handle)
        self.patch = PatchModel(
            self.pad,
            ObjectGeometry(spec.shape, spec.size),
            object_compliance_mm_per_n=compliance,
            kernel=c.tactile_kernel,
        )
        self.patch.set_pad_layout(_R_PAD_G, self.pad.apex_height_mm * 1e-3)
        self.tcp = TcpTrajectory(start)
        self.servo = GripperServo(width_mm=width0, target_mm=width0)
        self.servo.requested_pos = self.servo.position_register
        self._dt = 1.0 / self.physics_hz
        self._frame_period = 1.0 / self.frame_hz
        self.time_s = 0.0
        self._step_count = 0
        self._next_frame_step = 0
        self._frame_index = -1
        self._frames: tuple[TactileFrame, ...] = ()
        self._slip_sums = (0.0, 0.0)  # GroundTruth.slip_points_force_n at the last frame
        self._delivered_index = -1
        self._q = np.array(HOME_Q)
        self._shown: tuple[bytes, float] = (b"", -1.0)  # the TCP pose and opening the scene shows
        self._gripper_shown: tuple[Any, Any] = (None, None)  # (inputs, GripperState) of the last read
        self._arm_shown: tuple[Any, ...] = (None, None, None, None)  # (pos, rot, pose, twist) at rest
        self._grip_force_n = 0.0
        self._grasp_ref: F64 | None = None
        self._ever_held = False
        self._dropped = False
        self._held = False
        self._z_let_go: float | None = None
        self._configured += 1
        self._truth: tuple[tuple[int, int, int], Any, GroundTruth] | None = None
        self._schedules_changed()
        self._cur_mu = self._mu(0.0)
        self._world.set_mass(self._mass(0.0))
        self._update_display()
        if self._direct is not None:
            # compiles (or loads) the kernel now, not in the first steps
            self._run_direct(direct.FREE, 0, np.zeros(TcpTrajectory.MOTION_SIZE))

    def _on_activate(self) -> None:
        self.servo.active = True
        if self._frame_index < 0:
            self._physics_prepare()
            self._emit_frame()

    def _on_read(self) -> Observation:
        if self.read_advances == "frame" and self.state is LifecycleState.ACTIVE:
            while self._frame_index <= self._delivered_index:
                self._advance(1 << 30)
        if not self._frames:
            self._physics_prepare()
            self._emit_frame()
        fresh = self._frame_index > self._delivered_index
        self._delivered_index = self._frame_index
        self._update_display()
        return Observation(
            time_s=self.time_s,
            tactile=self._frames,
            gripper=self._gripper_state(),
            arm=self._arm_state(),
            tactile_fresh=(fresh, fresh),
        )

    def _on_write(self, command: Command) -> None:
        g = command.gripper
        if g is not None:
            self.servo.request(int(g.POS), int(g.SPE), int(g.FOR))
        a = command.arm
        if a is not None:
            self._arm_request(a)

    def _on_deactivate(self) -> None:
        self.servo.active = False
        self.tcp.stop(10.0)

    def _on_close(self) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None

    # -- public extras ------------------------------------------------------------------------------
    def step(self, duration_s: float) -> None:
        """Advance the simulation by ``duration_s`` (whole physics steps); only while active."""
        if self.state is not LifecycleState.ACTIVE:
            raise BackendStateError(
                f"{self.name}: step() refused in state {brief(self.state.value)} (needs active)"
            )
        n = max(1, round(duration_s * self.physics_hz))
        while n > 0:
            n -= self._advance(n)

    def set_schedules(self, *, mu: Any = None, mass_kg: Any = None) -> None:
        """Replace the mu(t) and/or mass(t) schedules (numbers or ``{schedule: ...}``), times in sim s."""
        if mu is not None:
            self._mu = parse_schedule(mu, "mu", minimum=0.0, strict_min=True)
        if mass_kg is not None:
            self._mass = parse_schedule(mass_kg, "mass_kg", minimum=0.0, strict_min=True)
        self._schedules_changed()
        if self._world is not None:  # what the next step would read, now
            w, t = self._world, self.time_s
            self._cur_mu = self._mu(t)
            m = self._mass(t)
            if m != w.mass_kg and abs(m - w.mass_kg) > 1e-6 * m:
                w.set_mass(m)

    def _schedules_changed(self) -> None:
        # a schedule of one value need not be evaluated every step
        self._mu_varies = len(set(self._mu.values)) > 1
        self._mass_varies = len(set(self._mass.values)) > 1

    @property
    def world(self) -> SimWorld:
        if self._world is None:
            raise BackendStateError(f"{self.name}: not configured")
        return self._world

    def ground_truth(self) -> GroundTruth:
        # the truth changes only with the physics: asked again within a step (a truth-reading
        # controller and the runner's row both ask), it is the same
        key = (self._configured, self._step_count, self._frame_index)
        cached = self._truth
        if cached is not None and cached[0] == key and cached[1] is self.patch.last:
            return cached[2]
        truth = self._ground_truth()
        self._truth = (key, self.patch.last, truth)
        return truth

    def _ground_truth(self) -> GroundTruth:
        w = self.world
        st = w.object_state()
        fn, ft = self._pad_fn_ft()
        mu = self._cur_mu
        m = w.mass_kg
        a = self.tcp.lin_acc if self._held else np.zeros(3)
        load = m * (a - _GRAVITY)
        y_g = self.tcp.rot[:, 1]
        load_t = load - (load @ y_g) * y_g
        last = self.patch.last
        f_obj = last.wrench_on_object[:3] if last is not None else np.zeros(3)
        f_pads = last.pad_force_n if last is not None else np.zeros((2, 3))
        return GroundTruth(
            time_s=self.time_s,
            mu=mu,
            mass_kg=m,
            slip_mm=self._slip_mm(st.pos),
            stick_fraction=self.patch.stick_fraction(),
            slip_load_fraction=self.patch.slip_load_fraction(),
            normal_force_n=fn,
            tangential_force_n=ft,
            held=self._held,
            dropped=self._dropped,
            min_normal_force_n=float(np.linalg.norm(load_t) / (2.0 * mu)),
            object_pos_m=_vec3(st.pos),
            object_lin_vel_m_s=_vec3(st.lin_vel),
            patch_force_on_object_n=_vec3(f_obj),
            patch_force_on_pads_n=(_vec3(f_pads[0]), _vec3(f_pads[1])),
            slip_points_force_n=self._slip_sums,
        )

    # -- physics ------------------------------------------------------------------------------------
    def _pad_poses(self) -> tuple[F64, F64]:
        """(rot 2x3x3, pos 2x3) of the sensor frames in the world."""
        R = self.tcp.rot
        half = self.servo.width_mm * 5e-4 + self.pad.apex_height_mm * 1e-3
        return R @ _R_PAD_G, self.tcp.pos + np.outer(_SIDE_SIGN * half, R[:, 1])

    def _physics_prepare(self) -> None:
        """Evaluate the patch at the current state without stepping (for the first frame)."""
        w, tcp, st = self.world, self.tcp, self.world.object_state()
        self.patch.step_gripper(
            grip_rot=tcp.rot, grip_pos=tcp.pos, grip_lin_vel=tcp.lin_vel, grip_ang_vel=tcp.ang_vel,
            half_width_m=self.servo.width_mm * 5e-4, finger_speed_m_s=self.servo.velocity_mm_s * 5e-4,
            obj_pos=st.pos, obj_rot=st.rot, obj_lin_vel=st.lin_vel, obj_ang_vel=st.ang_vel, mu=self._cur_mu,
            dt_s=self._dt, mass_kg=w.mass_kg, inertia_diag=w.inertia_diag, external_wrench=None,
            implicit=False,
        )  # fmt: skip

    def _advance(self, max_steps: int) -> int:
        """At least one and at most ``max_steps`` physics steps, up to the next frame; returns how
        many. Steps in which only the object and the fingers move run in one compiled call
        (:func:`twin.sim.direct.run_steps`) when the C API is at hand; the others, one by one,
        in :meth:`_physics_step`."""
        grasp = self._direct_grasp()
        motion = self.tcp.motion() if grasp >= 0 else None
        if motion is None:
            self._physics_step()
            return 1
        patch = self.patch
        entry_last = patch.last
        code, done, kind, changed, on_table, grip, lin_ok, out, f_idx, f_stick, f_pts, f_out, f_dV = (
            self._run_direct(grasp, max_steps, motion)
        )
        if code != direct.OK:
            raise BackendStateError(f"{self.name}: PyBullet's C API failed in a step (code {int(code)})")
        mu, dt = self._cur_mu, self._dt
        if kind == 1:
            patch.last = patch.compiled_result(f_idx, f_stick, f_pts, out, f_dV, mu, dt, True)
        elif kind == 2:
            # a linear step follows a full step with contact: made in the call, or before it
            prev = entry_last
            if len(f_idx):
                prev = patch.compiled_result(f_idx, f_stick, f_pts, f_out, f_dV, mu, dt, True)
            assert prev is not None
            patch.last = patch.linear_result(out, prev)
        patch.linear_ok = bool(lin_ok)
        self._grip_force_n = float(grip)
        self._step_count += int(done)
        self.time_s = self._step_count * self._dt
        if changed:
            self._update_grasp_state(patch.last, bool(on_table))
        if self._step_count >= self._next_frame_step:
            self._emit_frame()
        return int(done)

    def _run_direct(self, grasp: int, max_steps: int, motion: F64) -> tuple[Any, ...]:
        assert self._direct is not None
        api, handle = self._direct
        w, tcp, patch = self.world, self.tcp, self.patch
        servo = self.servo.state()
        moving = motion[0] != 0.0
        pos, lin_vel, ang_vel, lin_acc = (
            (tcp.pos.copy(), tcp.lin_vel.copy(), tcp.ang_vel.copy(), tcp.lin_acc.copy())
            if moving
            else (tcp.pos, tcp.lin_vel, tcp.ang_vel, tcp.lin_acc)  # not written at rest
        )
        last = patch.last
        idx = last.idx if last is not None else np.zeros(0, dtype=np.intp)
        n = len(idx)
        res = direct.run_steps(
            api, handle, w.object, w.table, max_steps, self._step_count, self._next_frame_step,
            self.multirate, grasp, bool(patch.linear_ok), last is not None, n, int(idx[0]) if n else 0,
            int(idx[-1]) if n else 0, w.bounding_radius_m, float(w.mass_kg), GRAVITY_M_S2, tcp.rot, motion,
            pos, lin_vel, ang_vel, lin_acc, servo, float(self._cur_mu), self._dt, w.inertia_diag,
            *patch.kernel_args, LINEAR_MAX_REL_SPEED_M_S, LINEAR_MAX_REL_RATE_RAD_S,
        )  # fmt: skip
        self.servo.load_state(servo)
        if moving:
            tcp.load_motion(motion, pos, lin_vel, ang_vel, lin_acc)
        return res

    def _direct_grasp(self) -> int:
        """The grasp's state the next steps may run compiled in (twin.sim.direct: FREE, HELD or
        GRIPPED), or -1 when they must run here."""
        if self._direct is None or self._mu_varies or self._mass_varies:
            return -1
        if self._z_let_go is not None:
            return -1
        if self._held:
            return direct.HELD if self._grasp_ref is not None else -1
        if self._grasp_ref is None:
            return direct.FREE if not self._ever_held or self._dropped else -1
        return direct.GRIPPED if not self._ever_held else -1

    def _physics_step(self) -> None:
        # one physics step through pybullet's Python API; twin.sim.direct.run_steps is the same step
        # compiled, and the two must stay in step (tests/test_sim_direct.py)
        w = self.world
        tcp = self.tcp
        servo = self.servo
        t = self.time_s
        mu = self._mu(t) if self._mu_varies else self._cur_mu
        self._cur_mu = mu
        m = self._mass(t) if self._mass_varies else w.mass_kg
        if m != w.mass_kg and abs(m - w.mass_kg) > 1e-6 * m:
            w.set_mass(m)
        pos, rot, lin, ang = w.object_state()
        # known forces over the step for the implicit solve: gravity and the table's last reaction
        fx = fy = fz = 0.0
        on_table = False
        if float(pos[2]) - w.bounding_radius_m < 0.01:
            (fx, fy, fz), on_table = w.table_force()
        ext = np.array((fx, fy, fz - m * GRAVITY_M_S2, 0.0, 0.0, 0.0))
        finger_speed = servo.velocity_mm_s
        # between full per-point steps, one on the last linearisation while the fingers are still and
        # no frame (which reads the per-point forces) is due
        linear = self.multirate and finger_speed == 0.0 and self._step_count + 1 < self._next_frame_step
        res = self.patch.advance(
            tcp.rot, tcp.pos, tcp.lin_vel, tcp.ang_vel, servo.width_mm * 5e-4, finger_speed * 5e-4, pos, rot,
            lin, ang, mu, self._dt, w.mass_kg, w.inertia_diag, ext, self.implicit, linear,
        )  # fmt: skip
        if len(res.idx):
            w.apply_wrench(res.wrench_on_object, pos)
            # grip force: the pads' normal reaction along the closing axis
            (a0, a1, a2), (b0, b1, b2) = res.pad_force_n.tolist()
            y0, y1, y2 = tcp.rot[:, 1].tolist()
            self._grip_force_n = 0.5 * ((a0 - b0) * y0 + (a1 - b1) * y1 + (a2 - b2) * y2)
        else:
            self._grip_force_n = 0.0
        w.step()
        if not tcp.at_rest:
            tcp.update(self._dt)
        if servo.active and not servo.settled:
            servo.update(self._dt, self._grip_force_n)
        self._step_count += 1
        self.time_s = self._step_count * self._dt
        self._update_grasp_state(res, on_table)
        if self._step_count >= self._next_frame_step:
            self._emit_frame()

    def _update_grasp_state(self, res: Any, on_table: bool) -> None:
        """held: off the table and carried by both pads. dropped (latched until the next grasp): after
        being held the object slid more than 20 mm in the grip, or left the pads and fell more than
        10 mm below where it was let go (a deliberate release on the table is not a drop)."""
        n = self.patch.n_per_pad
        idx = res.idx
        both = len(idx) > 0 and idx[0] < n <= idx[-1]  # idx is sorted, pad 0 first
        if both and self._grasp_ref is None:
            self._grasp_ref = self._object_in_pads(self.world.object_state().pos)
            self._dropped = False
        held = both and not on_table
        if held:
            self._ever_held = True
            self._z_let_go = None
        elif self._ever_held and not self._dropped:
            if both:
                if max(self._slip_mm(self.world.object_state().pos)) > 20.0:
                    self._dropped = True
            else:
                z = float(self.world.object_state().pos[2])
                if self._z_let_go is None:
                    self._z_let_go = z
                elif self._z_let_go - z > 0.01:
                    self._dropped = True
        if len(idx) == 0:
            self._grasp_ref = None
            if on_table and self._z_let_go is not None:
                self._ever_held = False
                self._z_let_go = None
        self._held = held

    def _object_in_pads(self, obj_pos: F64) -> F64:
        """The object's position in each sensor frame (2 x 3): (obj_pos - pos_k) @ rot_k."""
        rot, pos = self._pad_poses()
        return np.matmul((obj_pos - pos)[:, None, :], rot)[:, 0, :]

    def _slip_mm(self, obj_pos: F64) -> tuple[float, float]:
        """How far the object has moved in each pad's plane since the grasp began [mm]."""
        ref = self._grasp_ref
        if ref is None:
            return (0.0, 0.0)
        (x0, y0, _), (x1, y1, _) = ((self._object_in_pads(obj_pos) - ref) * 1e3).tolist()
        return (math.sqrt(x0 * x0 + y0 * y0), math.sqrt(x1 * x1 + y1 * y1))

    def _pad_fn_ft(self) -> tuple[tuple[float, float], tuple[float, float]]:
        return self.patch.pad_normal_tangential_n()

    # -- sensors --------------------------------------------------------------------------------------
    def _emit_frame(self) -> None:
        self._frame_index += 1
        self._next_frame_step = round((self._frame_index + 1) * self._frame_period * self.physics_hz)
        # the sensors' noise, per pad the force's components then the displacement's, drawn in one
        # call: the same numbers as a Generator.normal call per array
        sf, sd = self.sensor_noise_n, self.displacement_noise_mm
        z = self._rng.standard_normal(6 * self.patch.n_per_pad * ((sf > 0) + (sd > 0)))
        # with the truth the reference reads at this frame: the slipping points' measured sums
        pads, self._slip_sums = self.patch.measured_arrays(z, sf, sd)
        frames = []
        for k, (force, disp, normals, positions, resultant_force, resultant_moment) in enumerate(pads):
            frames.append(at_sensor_precision(
                {
                    "SN": SENSOR_SERIALS[k],
                    "index": self._frame_index,
                    "sendTimestamp": self.time_s,
                    "recvTimestamp": self.time_s + 0.001,
                    "message": "",
                    "3D_Positions": positions,
                    "3D_Displacements": disp,
                    "3D_Normals": normals,
                    "3D_Forces": force,
                    "3D_ResultantForce": resultant_force,
                    "3D_ResultantMoment": resultant_moment,
                }
            ))  # fmt: skip
        self._frames = tuple(frames)

    # -- arm and gripper ------------------------------------------------------------------------------
    def _arm_request(self, a: ArmMotion) -> None:
        if a.kind == "moveL":
            self.tcp.move_l(a.target, a.speed, a.acceleration)
        elif a.kind == "servoL":
            self.tcp.servo_l(a.target, a.speed, a.acceleration, a.lookahead_time)
        elif a.kind == "speedL":
            self.tcp.speed_l(a.target, a.acceleration, a.time)
        else:
            self.tcp.stop(a.acceleration)

    def tool_clearances_m(self) -> tuple[float, ...]:
        """The distances of the gripper's parts to the table and the object [m] at the present TCP and
        opening (:meth:`SimWorld.tool_clearances_m`): what a UR controller's ``tool_contact`` senses
        through its joint currents, read from the scene."""
        return self.world.tool_clearances_m(self.tcp.pos, self.tcp.rot, self.servo.width_mm * 5e-4)

    def _flange(self) -> tuple[F64, tuple[float, ...]]:
        R = self.tcp.rot
        pos = self.tcp.pos - R[:, 2] * TCP_OFFSET_M
        rv = self.tcp.rotvec()
        th = float(np.linalg.norm(rv))
        axis = rv / th if th > 1e-12 else np.array([1.0, 0.0, 0.0])
        quat = (*(axis * math.sin(th / 2)), math.cos(th / 2))
        return pos, quat

    def _update_display(self) -> None:
        """Place the scene's gripper at the TCP with its opening, and the arm at the trajectory's joint
        angles (``update_arm_ik``: by inverse kinematics after a Cartesian motion); only what moved since
        the last call: the arm at rest keeps its joint angles."""
        tcp = self.tcp
        pose = tcp.pos.tobytes() + tcp.rot.tobytes()
        width = self.servo.width_mm
        if pose == self._shown[0]:
            if width != self._shown[1]:
                self.world.set_gripper_opening(width * 5e-4)
                self._shown = (pose, width)
            return
        pos, quat = self._flange()
        self.world.set_gripper(pos, quat, width * 5e-4)
        if self.update_arm_ik:
            self._q = tcp.joints()
            self.world.set_arm(self._q)
        self._shown = (pose, width)

    def _gripper_state(self) -> GripperState:
        s = self.servo
        active = self.state is LifecycleState.ACTIVE
        key = (s.width_mm, s.requested_pos, s.obj, active)
        if self._gripper_shown[0] != key:  # the registers change only with these
            self._gripper_shown = (key, GripperState(
                POS=s.position_register,
                PRE=s.requested_pos,
                OBJ=s.obj if active else 3,
                STA=3 if active else 0,
                FLT=0,
                width_mm=float(s.width_mm),
            ))  # fmt: skip
        return self._gripper_shown[1]

    def _arm_state(self) -> ArmState:
        tcp = self.tcp
        shown = self._arm_shown
        if not (tcp.at_rest and shown[0] is tcp.pos and shown[1] is tcp.rot):
            # kept only when made at rest: nothing changes then until the next motion request
            shown = self._arm_shown = (tcp.pos if tcp.at_rest else None, tcp.rot, tcp.pose(), tcp.twist())
        return ArmState(tcp_pose=shown[2], tcp_speed=shown[3], q=_vec6(self._q), timestamp_s=self.time_s)
