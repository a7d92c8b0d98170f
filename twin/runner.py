"""The closed loop, one for every backend: read -> contact metrics -> estimator -> controller ->
write, once per control tick, with a task sequencer walking the scenario's phases.

The runner knows no backend by name: it is handed an object that implements
:class:`~twin.backend.Backend`. The estimator and controller see only the Observation (tactile
frames, gripper and arm state); a backend that also offers ground truth
(:class:`~twin.backend.GroundTruthSource`) has it recorded beside each tick for scoring, and
nothing in the control path reads it.

Two pacings: ``realtime`` sleeps to hold the control rate against the wall clock (the demo, the
real rig); ``fast`` runs as fast as the backend allows (tests, sweeps). Each
:meth:`~twin.backend.Backend.read` returns the newest frames; the twin simulates up to its next
30 Hz tactile frame on each read, so one tick is one frame period of simulated time.
"""

from __future__ import annotations

import functools
import logging
import math
import queue
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any, Literal

import numpy as np

from controllers import (
    DEFAULT_POINT_THRESHOLD_N,
    ControllerOutput,
    Estimate,
    GraspContact,
    InvalidFrameError,
    Phase,
    grasp_contact,
)
from twin.backend import (
    Backend,
    Command,
    GripperRequest,
    GroundTruthSource,
    Observation,
    frame_forces_normals,
)
from twin.errors import TwinConfigError, brief
from twin.estimators import ESTIMATORS, RECOMMENDED_STACK, GraspStack, make_stack, reads_truth
from twin.scenario import Scenario
from twin.sequencer import Sequencer

__all__ = ["Pacing", "RunResult", "Runner", "Snapshot", "summarise"]

log = logging.getLogger(__name__)
Pacing = Literal["realtime", "fast"]


@dataclass(frozen=True, slots=True)
class Snapshot:
    """Everything one tick produced, for the dashboard and the recorder (read-only)."""

    tick: int
    time_s: float
    wall_s: float
    phase: str
    step_index: int
    observation: Observation
    contact: GraspContact | None
    estimate: Estimate | None
    mu_control: float
    output: ControllerOutput
    cf_target: float
    delta_cf: float
    events: tuple[str, ...]
    truth: Any = None
    tick_compute_s: float = 0.0
    object_name: str | None = None
    command: Command | None = None
    calibration: dict[str, float] | None = None


@dataclass
class RunResult:
    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    events: list[tuple[float, str]] = field(default_factory=list)


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


def _truth_dict(truth: Any) -> dict[str, Any]:
    """The truth as a flat dict (its values are immutable: numbers, tuples, booleans)."""
    if truth is None:
        return {}
    if is_dataclass(truth) and not isinstance(truth, type):
        return {name: getattr(truth, name) for name in _field_names(type(truth))}
    return dict(truth)


class Runner:
    """Runs one scenario on one backend with one estimator and controller."""

    def __init__(
        self,
        backend: Backend,
        scenario: Scenario,
        *,
        estimator: str = RECOMMENDED_STACK[0],
        controller: str = RECOMMENDED_STACK[1],
        seed: int = 0,
        pacing: Pacing = "fast",
        duration_s: float | None = None,
        sinks: Sequence[Callable[[Snapshot], None]] = (),
        commands: queue.Queue[tuple[str, Any]] | None = None,
        progress: Callable[[float, float], None] | None = None,
        stale_frame_limit: int = 3,
        calibration_frames: int = 10,
    ) -> None:
        self.backend = backend
        self.scenario = scenario
        self.estimator_name = estimator
        self.controller_name = controller
        self.seed = seed
        self.pacing = pacing
        self.duration_s = duration_s if duration_s is not None else scenario.duration_s
        self.period_s = 1.0 / scenario.control_hz
        self.sinks = list(sinks)
        self.commands = commands
        self.progress = progress
        self.stale_frame_limit = stale_frame_limit
        self.stop_requested = False
        self.reset_requested = False
        self.counters = {"invalid_frames": 0, "stale_ticks": 0, "sink_errors": 0}
        self.calibration_frames = calibration_frames
        self.point_noise_n: float | None = None  # measured at start-up
        self.point_threshold_n = DEFAULT_POINT_THRESHOLD_N

    # -- one grasp stack per run (reset rebuilds it) ---------------------------------------
    def _build_stack(self, threshold_n: float) -> GraspStack:
        return make_stack(
            self.scenario,
            estimator=self.estimator_name,
            controller=self.controller_name,
            contact_threshold_n=threshold_n,
            rng=np.random.default_rng(self.seed),
        )

    def _drain_commands(self, stack: GraspStack, events: list[str]) -> None:
        if self.commands is None:
            return
        while True:
            try:
                name, value = self.commands.get_nowait()
            except queue.Empty:
                return
            try:
                if name == "stop":
                    self.stop_requested = True
                elif name == "reset":
                    self.stop_requested = self.reset_requested = True
                elif name == "start":
                    pass  # already running
                elif name == "estimator":
                    if value not in ESTIMATORS:
                        raise ValueError(
                            f"unknown estimator {brief(value)}; known: {', '.join(sorted(ESTIMATORS))}"
                        )
                    self.estimator_name = str(value)  # takes effect at the next start or reset
                elif name in ("cf_target", "kp_mm"):
                    stack.controller.set_config(stack.controller.config.replace(**{name: float(value)}))
                    if name == "cf_target":
                        stack.set_cf_target(float(value))
                else:
                    events.append(f"command_unknown:{name}")
                    continue
                events.append(f"command:{name}={value}")
            except (ValueError, TypeError) as e:
                events.append(f"command_refused:{name}:{e}")

    def run(self) -> RunResult:
        b = self.backend
        if reads_truth(self.controller_name) and not isinstance(b, GroundTruthSource):
            raise TwinConfigError(  # before anything is activated or moves
                f"controller {brief(self.controller_name)} reads ground truth (an evaluation reference); "
                f"backend {brief(getattr(b, 'name', type(b).__name__))} has none"
            )
        b.activate()
        try:
            return self._loop()
        finally:
            b.deactivate()

    def _contact(
        self, obs: Observation, last_index: list[int | None], stale: list[int]
    ) -> GraspContact | None:
        if obs.tactile_fresh:  # the backend says which frames are new
            fresh = [bool(f) for f in obs.tactile_fresh]
        else:  # else a frame is new when its index moved on
            fresh = [
                last_index[i] is None or frame.get("index") != last_index[i]
                for i, frame in enumerate(obs.tactile)
            ]
        if not any(fresh):
            stale[0] += 1
            self.counters["stale_ticks"] += 1
            return None
        stale[0] = 0
        for i, frame in enumerate(obs.tactile):
            last_index[i] = frame.get("index")
        try:
            return grasp_contact(
                [frame_forces_normals(f) for f in obs.tactile], point_threshold_n=self.point_threshold_n
            )
        except (InvalidFrameError, KeyError, ValueError) as e:
            self.counters["invalid_frames"] += 1
            log.warning("rejected tactile frame: %s", e)
            return None

    def _loop(self) -> RunResult:
        b = self.backend
        sc = self.scenario
        truth_source = b if isinstance(b, GroundTruthSource) else None
        obs = self._calibrate(b.read())
        estimator_name = self.estimator_name
        stack = self._build_stack(self._contact_threshold())
        feed_truth = reads_truth(self.controller_name)
        if self.point_noise_n is not None and hasattr(stack.filter.model, "point_noise_n"):
            if "point_noise_n" not in sc.model_params(estimator_name):  # the scenario's value wins
                model = stack.filter.model
                model.config = replace(model.config, point_noise_n=self.point_noise_n)  # type: ignore[attr-defined]
        seq = Sequencer(sc, stack.controller)
        rows: list[dict[str, Any]] = []
        all_events: list[tuple[float, str]] = []
        t0_sim = obs.time_s
        first = seq.begin(0.0, obs.arm, obs.gripper.width_mm)
        all_events += [(0.0, e) for e in first]
        last_index: list[int | None] = [None] * len(obs.tactile)
        stale = [0]
        estimate: Estimate | None = None
        wall0 = time.perf_counter()
        next_deadline = wall0
        tick = 0
        n_ticks = math.ceil(self.duration_s / self.period_s)
        # a failed reach's release runs past the scenario's duration, bounded, until it is commanded open
        n_abort = n_ticks + math.ceil(RELEASE_GRACE_S / self.period_s)
        take_events = getattr(b, "take_events", None)  # a backend's own events (the rig's interlock)
        while (tick < n_ticks or (seq.aborting and tick < n_abort)) and not self.stop_requested:
            events: list[str] = [f"backend:{e}" for e in take_events()] if take_events is not None else []
            self._drain_commands(stack, events)
            c0 = time.perf_counter()
            t = obs.time_s - t0_sim
            contact = self._contact(obs, last_index, stale)
            if contact is None and stale[0] > self.stale_frame_limit:
                events.append("tactile_watchdog")
            if contact is not None:
                estimate = stack.update(contact)
            mu_ctl = stack.mu_for_control(estimate)
            if feed_truth:
                stack.controller.observe_truth(truth_source.ground_truth())  # type: ignore[union-attr,attr-defined]
            out = stack.controller.step(contact, mu_ctl, obs.gripper.width_mm)
            st = seq.tick(t, out, obs.arm)
            cmd = Command(GripperRequest(out.command.position, out.command.speed, out.command.force), st.arm)
            compute_s = time.perf_counter() - c0
            b.write(cmd)
            truth = truth_source.ground_truth() if truth_source is not None else None
            events += list(out.events) + list(st.events)
            all_events += [(t, e) for e in events if e not in _QUIET_EVENTS]
            rows.append(
                self._row(tick, t, obs, contact, estimate, mu_ctl, out, st.step_index, truth, compute_s)
            )
            if self.sinks:
                snap = Snapshot(
                    tick,
                    t,
                    time.perf_counter() - wall0,
                    out.phase.value,
                    st.step_index,
                    obs,
                    contact,
                    estimate,
                    mu_ctl,
                    out,
                    stack.controller.config.cf_target,
                    stack.controller.config.delta_cf,
                    tuple(events),
                    truth,
                    compute_s,
                    sc.object,
                    cmd,
                    self.calibration,
                )
                for sink in self.sinks:
                    try:
                        sink(snap)
                    except Exception:  # a display must never stop the loop
                        self.counters["sink_errors"] += 1
                        log.exception("snapshot sink failed")
            tick += 1
            if self.progress is not None:
                self.progress(t, self.duration_s)
            if st.finished:
                break
            if self.pacing == "realtime":
                next_deadline += self.period_s
                delay = next_deadline - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                else:
                    next_deadline = time.perf_counter()  # overrun: do not try to catch up
            obs = b.read()
        wall = time.perf_counter() - wall0
        summary = summarise(
            rows,
            scenario=sc.name,
            backend=getattr(b, "name", type(b).__name__),
            estimator=estimator_name,
            controller=self.controller_name,
            seed=self.seed,
            wall_time_s=wall,
            release_started_s=seq.release_started_s,
        )
        summary["counters"] = dict(self.counters)
        summary["tactile_noise_n"] = self.point_noise_n
        summary["point_threshold_n"] = self.point_threshold_n
        summary["events"] = [f"{t:.3f} {e}" for t, e in all_events][:200]
        return RunResult(rows, summary, all_events)

    def _calibrate(self, obs: Observation) -> Observation:
        """Measure the tactile noise floor on the first frames, before reach moves the fingers.

        Nothing touches the pads then (the rig zeroes them with $C at the same moment), so the
        spread of the point forces is the sensor's noise: a robust per-component sigma (median
        absolute deviation) over ``calibration_frames`` frames of both sensors. The contact-area
        mask of the metrics is set at 4 sigma of it (never below 1 mN), and a field-aware
        estimator gets it as its per-point noise, unless the scenario sets one.
        """
        recorded = getattr(self.backend, "tactile_calibration", None)
        cal = recorded() if callable(recorded) else None
        if cal:  # a replay: the recorded run's own values, so that the metrics come out the same
            self.point_noise_n = float(cal["tactile_noise_n"])
            self.point_threshold_n = float(cal["point_threshold_n"])
            return obs
        samples = []
        for k in range(self.calibration_frames):
            for frame in obs.tactile:
                f = frame.get("3D_Forces")
                if f is not None:
                    arr = np.asarray(f, dtype=np.float64)
                    if arr.size and np.all(np.isfinite(arr)):
                        samples.append(arr.ravel())
            if k + 1 < self.calibration_frames:
                obs = self.backend.read()
        if samples:
            x = np.concatenate(samples)
            sigma = float(1.4826 * np.median(np.abs(x - np.median(x))))
            self.point_noise_n = max(sigma, 1e-5)
            self.point_threshold_n = max(4.0 * sigma, 0.001)
        return obs

    @property
    def calibration(self) -> dict[str, float] | None:
        if self.point_noise_n is None:
            return None
        return {"tactile_noise_n": self.point_noise_n, "point_threshold_n": self.point_threshold_n}

    def _contact_threshold(self) -> float:
        return float(self.scenario.object_spec().contact_threshold_n)

    @staticmethod
    def _row(
        tick: int,
        t: float,
        obs: Observation,
        contact: GraspContact | None,
        est: Estimate | None,
        mu_ctl: float,
        out: ControllerOutput,
        step_index: int,
        truth: Any,
        compute_s: float,
    ) -> dict[str, Any]:
        row: dict[str, Any] = {
            "tick": tick,
            "t_s": t,
            "phase": out.phase.value,
            "step": step_index,
            "fresh": contact is not None,
            "fn_n": contact.normal_force_n if contact is not None else math.nan,
            "fn_max_n": contact.max_normal_force_n if contact is not None else math.nan,
            "ft_n": contact.tangential_force_n if contact is not None else math.nan,
            "cf": out.cf if out.cf is not None else math.nan,
            "mu_hat": est.mean if est is not None else math.nan,
            "mu_std": est.std if est is not None else math.nan,
            "mu_ci_low": est.ci_low if est is not None else math.nan,
            "mu_ci_high": est.ci_high if est is not None else math.nan,
            "mu_control": mu_ctl,
            "width_mm": obs.gripper.width_mm,
            "width_cmd_mm": out.command.width_mm,
            "pos_cmd": out.command.position,
            "dx_mm": out.dx_mm,
            "tcp_z_m": obs.arm.tcp_pose[2],
            "compute_ms": compute_s * 1e3,
            "events": ";".join(out.events),
        }
        for k, v in _truth_dict(truth).items():
            if isinstance(v, list | tuple) and v and isinstance(v[0], int | float):
                for i, x in enumerate(v):
                    row[f"gt_{k}_{i}"] = x
            elif isinstance(v, int | float | bool):
                row[f"gt_{k}"] = v
        return row


#: how long a run may go on past its duration to open the gripper after a failed reach
RELEASE_GRACE_S = 5.0
_QUIET_EVENTS = frozenset({"range_limited", "step_limited", "quantization_hold"})
_HOLDING = (Phase.LIFT.value, Phase.HOLD.value, Phase.REPLACE.value)


def _round9(x: float) -> float:
    return float(f"{x:.9g}")


def _median(xs: list[float]) -> float | None:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.median(xs)) if xs else None


def summarise(
    rows: list[dict[str, Any]],
    *,
    scenario: str,
    backend: str,
    estimator: str,
    controller: str,
    seed: int,
    wall_time_s: float,
    release_started_s: float | None,
) -> dict[str, Any]:
    """The run's summary (the CLI's --summary JSON). Ground-truth fields are None without truth."""
    has_truth = bool(rows) and "gt_mu" in rows[0]
    sim_time = rows[-1]["t_s"] + (rows[1]["t_s"] - rows[0]["t_s"] if len(rows) > 1 else 0.0) if rows else 0.0
    holding = [r for r in rows if r["phase"] in _HOLDING]
    hold = [r for r in rows if r["phase"] == Phase.HOLD.value]
    out: dict[str, Any] = {
        "scenario": scenario,
        "backend": backend,
        "estimator": estimator,
        "controller": controller,
        "seed": seed,
        "held": None,
        "dropped": None,
        "max_slip_mm": None,
        "mu_true_final": None,
        "mu_hat_final": None,
        "mu_abs_err_median": None,
        "grip_ratio_median": None,
        "peak_normal_force_n": max(
            (r["fn_max_n"] for r in rows if math.isfinite(r["fn_max_n"])), default=0.0
        ),
        # rounded where a float sum leaves noise (30.000000000000004 Hz): 9 significant digits
        "control_rate_hz": _round9(len(rows) / sim_time) if sim_time > 0 else 0.0,
        "sim_time_s": _round9(sim_time),
        "wall_time_s": wall_time_s,
        "real_time_factor": sim_time / wall_time_s if wall_time_s > 0 else None,
    }
    est = [r["mu_hat"] for r in rows if math.isfinite(r["mu_hat"])]
    out["mu_hat_final"] = est[-1] if est else None
    if has_truth:
        out["mu_true_final"] = rows[-1]["gt_mu"]
        out["dropped"] = any(bool(r.get("gt_dropped")) for r in rows)
        # held: the object was carried (off the table, in both pads) and had not been dropped
        # by the time release began (or by the end of the run if it never began)
        end = release_started_s if release_started_s is not None else math.inf
        before = [r for r in rows if r["t_s"] < end - 1e-9]
        out["held"] = any(bool(r.get("gt_held")) for r in before) and not any(
            bool(r.get("gt_dropped")) for r in before
        )
        slips = [
            max(abs(v) for k, v in r.items() if k.startswith("gt_slip_mm"))
            for r in holding
            if any(k.startswith("gt_slip_mm") for k in r)
        ]
        out["max_slip_mm"] = max(slips) if slips else 0.0
        out["mu_abs_err_median"] = _median([abs(r["mu_hat"] - r["gt_mu"]) for r in holding])
        from twin.evaluation.metrics import grip_ratios

        out["grip_ratio_median"] = _median(grip_ratios(hold))
    return out
