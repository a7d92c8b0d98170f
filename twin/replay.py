"""The replay backend: a recording fed back through the same runner, tick by tick.

``make_backend("replay")`` configured with ``{"path": "RUN.mcap"}`` (and optionally
``"loop": True``) returns the recorded Observations in order: the tactile frames bit for bit
(float64 arrays from the recording), the gripper and arm state, the recorded
``tactile_fresh``. ``write()`` logs the command (:attr:`ReplayBackend.commands`) and executes
nothing. ``ground_truth()`` returns the recorded truth of the tick last read (a dict; None on a
recording of the real rig), so the runner's summary scores a replay as it scored the run.

When the recording ends, reads go on returning the last observation with every frame stale
(``tactile_fresh`` False) and the clock advancing one recorded period per read; with
``loop: True`` it starts over instead, the clock running on.

The runner's own sequencer and controller drive the replay: phases are not taken from the
recording. With the same scenario, seed, estimator and controller they reproduce the recorded
ones (the inputs are the same frames and arm states), so the estimates match tick for tick;
:func:`compare_replay` checks that against the recorded ``/estimate`` channel.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from twin.backend import (
    ArmState,
    BackendBase,
    Command,
    GripperState,
    LifecycleState,
    Observation,
    register_backend,
)
from twin.errors import TwinConfigError, brief
from twin.recording import Recording, decode_frame, read_recording, tactile_topic
from twin.validate import key_names

__all__ = ["ReplayBackend", "compare_replay", "recorded_ticks"]

_KNOWN_KEYS = frozenset({"path", "loop"})


def recorded_ticks(rec: Recording) -> list[dict[str, Any]]:
    """Per tick: {"tick", "observation", "truth", "estimate", "controller", "command"} in tick order.

    Only ticks with the gripper, arm and every tactile channel present are kept (a truncated file
    always ends on a whole tick, since the recorder cuts chunks between ticks).
    """
    by_tick: dict[int, dict[str, Any]] = {}
    for topic, msgs in rec.messages.items():
        for m in msgs:
            by_tick.setdefault(int(m["tick"]), {})[topic] = m
    n_sensors = sum(1 for t in rec.schemas if t.startswith("/tactile/"))
    out: list[dict[str, Any]] = []
    for tick in sorted(by_tick):
        d = by_tick[tick]
        topics = [tactile_topic(i) for i in range(n_sensors)]
        if "/gripper/state" not in d or "/arm/state" not in d or any(t not in d for t in topics):
            continue
        g, a = d["/gripper/state"], d["/arm/state"]
        frames = tuple(decode_frame(d[t]) for t in topics)
        fresh_raw = [d[t].get("fresh") for t in topics]
        fresh = () if any(f is None for f in fresh_raw) else tuple(bool(f) for f in fresh_raw)
        obs = Observation(
            time_s=float(g["obs_time_s"]),
            tactile=frames,
            gripper=GripperState(
                int(g["POS"]),
                int(g["PRE"]),
                int(g["OBJ"]),
                int(g["STA"]),
                int(g["FLT"]),
                float(g["width_mm"]),
            ),
            arm=ArmState(
                tuple(a["tcp_pose"]),
                tuple(a["tcp_speed"]),
                tuple(a["q"]),
                float(a.get("timestamp_s", 0.0)),
            ),
            tactile_fresh=fresh,
        )
        truth = d.get("/ground_truth")
        if truth is not None:
            truth = {k: v for k, v in truth.items() if k not in ("tick", "time_s", "wall_s")}
            if "sim_time_s" in truth:  # GroundTruth.time_s, renamed on the wire
                truth["time_s"] = truth.pop("sim_time_s")
            truth = {k: _none_to_nan(v) for k, v in truth.items()}
        out.append(
            {
                "tick": tick,
                "observation": obs,
                "truth": truth,
                "estimate": d.get("/estimate"),
                "controller": d.get("/controller"),
                "command": d.get("/command"),
            }
        )
    return out


def _none_to_nan(v: Any) -> Any:
    return math.nan if v is None else v


def _stale(obs: Observation, time_s: float) -> Observation:
    return Observation(
        time_s=time_s,
        tactile=obs.tactile,
        gripper=obs.gripper,
        arm=obs.arm,
        tactile_fresh=tuple(False for _ in obs.tactile),
    )


@register_backend("replay")
class ReplayBackend(BackendBase):
    """Plays a recording back; see the module docstring for config keys and behaviour."""

    def __init__(self, name: str = "replay") -> None:
        super().__init__(name=name, state=LifecycleState.UNCONFIGURED)
        self.recording: Recording | None = None
        self.ticks: list[dict[str, Any]] = []
        self.commands: list[Command] = []
        self.loop = False
        self._cursor = -1
        self._period_s = 1.0 / 30.0
        self._time_offset_s = 0.0
        self._current: dict[str, Any] | None = None
        self._stale_time_s = 0.0

    def _on_configure(self, config: dict[str, Any]) -> None:
        unknown = set(config) - _KNOWN_KEYS
        if unknown:
            raise TwinConfigError(
                f"unknown replay config key(s) {key_names(unknown)}; known: {', '.join(sorted(_KNOWN_KEYS))}"
            )
        if "path" not in config:
            raise TwinConfigError("replay needs config key 'path' (the .mcap recording)")
        path = Path(str(config["path"]))
        loop = config.get("loop", False)
        if not isinstance(loop, bool):
            raise TwinConfigError(f"loop must be true or false, got {brief(loop)}")
        rec = read_recording(path)
        ticks = recorded_ticks(rec)
        if not ticks:
            raise TwinConfigError(f"replay: {path} holds no complete tick")
        self.recording = rec
        self.ticks = ticks
        self.loop = loop
        hz = rec.run.get("control_hz")
        if len(ticks) > 1:
            self._period_s = (ticks[-1]["observation"].time_s - ticks[0]["observation"].time_s) / (
                len(ticks) - 1
            )
        elif isinstance(hz, int | float) and hz > 0:
            self._period_s = 1.0 / float(hz)
        self.commands = []
        self._cursor = -1
        self._time_offset_s = 0.0
        self._current = None

    # -- what a replay offers beyond the Backend protocol ------------------------------------------
    @property
    def n_ticks(self) -> int:
        return len(self.ticks)

    @property
    def period_s(self) -> float:
        return self._period_s

    @property
    def finished(self) -> bool:
        """Every recorded tick has been read (and not looping)."""
        return not self.loop and self._cursor >= len(self.ticks) - 1

    @property
    def recorded_estimates(self) -> list[dict[str, Any] | None]:
        """The recorded /estimate message per tick (None before the first contact)."""
        return [t["estimate"] for t in self.ticks]

    def _on_read(self) -> Observation:
        self._cursor += 1
        n = len(self.ticks)
        if self._cursor >= n and self.loop:
            span = self.ticks[-1]["observation"].time_s - self.ticks[0]["observation"].time_s
            self._time_offset_s += span + self._period_s
            self._cursor = 0
        if self._cursor < n:
            self._current = self.ticks[self._cursor]
            obs: Observation = self._current["observation"]
            if self._time_offset_s:
                obs = Observation(
                    time_s=obs.time_s + self._time_offset_s,
                    tactile=obs.tactile,
                    gripper=obs.gripper,
                    arm=obs.arm,
                    tactile_fresh=obs.tactile_fresh,
                )
            self._stale_time_s = obs.time_s
            return obs
        # past the end: the last observation, stale, the clock running on
        last: Observation = self.ticks[-1]["observation"]
        self._stale_time_s += self._period_s
        return _stale(last, self._stale_time_s)

    def tactile_calibration(self) -> dict[str, float] | None:
        """The recorded run's tactile noise floor and contact-area mask (None if not recorded)."""
        if self.recording is None:
            return None
        cal = self.recording.metadata.get("calibration")
        if not cal:
            return None
        return {k: float(v) for k, v in cal.items()}

    def _on_write(self, command: Command) -> None:
        self.commands.append(command)  # logged, never executed

    def ground_truth(self) -> dict[str, Any] | None:
        """The recorded truth of the tick last read (None on real-rig recordings or past the end)."""
        if self._current is None or self._cursor >= len(self.ticks):
            return None
        return self._current["truth"]


def compare_replay(rows: Sequence[Mapping[str, Any]], recording: str | Path | Recording) -> dict[str, Any]:
    """Replayed estimate (the runner's rows) against the recorded /estimate and /controller, by tick.

    Returns ticks compared, mu_hat max and median absolute difference, how many ticks match
    exactly, the phase agreement, and the first tick where the phases differ (None if never).
    """
    rec = recording if isinstance(recording, Recording) else read_recording(recording)
    est = {int(m["tick"]): m for m in rec.topic("/estimate")}
    ctl = {int(m["tick"]): m for m in rec.topic("/controller")}
    diffs: list[float] = []
    exact = 0
    compared = 0
    only_one = 0
    phase_same = 0
    phase_first_diff: int | None = None
    for r in rows:
        tick = int(r["tick"])
        if tick not in ctl:
            continue
        if ctl[tick]["phase"] == r["phase"]:
            phase_same += 1
        elif phase_first_diff is None:
            phase_first_diff = tick
        mu = r.get("mu_hat", math.nan)
        have_rec = tick in est
        have_new = mu is not None and math.isfinite(mu)
        if have_rec != have_new:
            only_one += 1
            continue
        if not have_rec:
            continue
        compared += 1
        d = abs(float(mu) - float(est[tick]["mean"]))
        diffs.append(d)
        exact += d == 0.0
    arr = np.asarray(diffs)
    return {
        "recording": str(rec.path),
        "recorded_ticks": len(ctl),
        "replayed_ticks": len(rows),
        "ticks_compared": compared,
        "ticks_estimate_in_one_only": only_one,
        "mu_hat_exact_ticks": exact,
        "mu_hat_abs_diff_max": float(arr.max()) if arr.size else None,
        "mu_hat_abs_diff_median": float(np.median(arr)) if arr.size else None,
        "phase_agreement": phase_same / max(1, sum(1 for r in rows if int(r["tick"]) in ctl)),
        "phase_first_diff_tick": phase_first_diff,
        "recording_complete": rec.complete,
    }
