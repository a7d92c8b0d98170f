"""The Python API: run a scenario on the twin, sweep a parameter, read a recording into arrays, and add a
controller or an observation model of your own (docs/api.md; examples/ has a script for each).

Everything here is what the command line does, without it: ``run_scenario`` is ``python -m twin run
--fast --headless``, ``sweep`` runs it once per value of one ``--set`` key, ``read_recording`` is what
``python -m twin replay`` reads. The closed loop itself (:class:`twin.runner.Runner`) takes any backend.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controllers import register_observation_model
from twin.estimators import register_controller
from twin.recording.reader import Recording, read_recording
from twin.runner import RunResult

__all__ = [
    "Recording",
    "RunResult",
    "read_recording",
    "recording_arrays",
    "recording_frame",
    "register_controller",
    "register_observation_model",
    "run_scenario",
    "sweep",
]


def run_scenario(
    scenario: str | Path | Any = "cup_watering",
    *,
    estimator: str = "paper",
    controller: str = "paper",
    seed: int | None = None,
    duration_s: float | None = None,
    overrides: Sequence[tuple[str, Any]] = (),
    record: str | Path | None = None,
) -> RunResult:
    """Run ``scenario`` (a packaged name, a YAML path or a :class:`~twin.scenario.Scenario`) on the
    headless twin as fast as it computes, with ``overrides`` (``--set`` pairs) applied to its file.
    The result's ``rows`` are the ticks (the trace's columns), ``summary`` the summary JSON's fields;
    ``record`` also writes an MCAP recording of the run."""
    from twin.backend import make_backend
    from twin.recording import Recorder
    from twin.recording.writer import replay_metadata
    from twin.runner import Runner
    from twin.scenario import Scenario, backend_config, load_scenario

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario, overrides)
    seed = sc.seed if seed is None else seed
    backend = make_backend("sim")
    recorder = None
    try:
        backend.configure(backend_config(sc, seed=seed, headless=True))
        sinks = []
        if record is not None:
            metadata = replay_metadata(
                sc,
                scenario_arg=sc.name if isinstance(scenario, Scenario) else str(scenario),
                seed=seed,
                overrides=overrides,
                estimator=estimator,
                controller=controller,
                backend="sim",
                duration_s=duration_s,
                pacing="fast",
            )
            recorder = Recorder(Path(record), metadata=metadata)
            sinks.append(recorder)
        runner = Runner(backend, sc, estimator=estimator, controller=controller, seed=seed,
                        duration_s=duration_s, sinks=sinks)  # fmt: skip
        return runner.run()
    finally:
        backend.close()
        if recorder is not None:
            recorder.close()


def sweep(
    scenario: str | Path,
    key: str,
    values: Iterable[Any],
    *,
    seeds: Sequence[int] = (0,),
    **run: Any,
) -> list[dict[str, Any]]:
    """Run ``scenario`` once per value of the ``--set`` key ``key`` and seed; one summary per run, with
    ``key`` and ``seed`` added (``run``: more keyword arguments of :func:`run_scenario`)."""
    out = []
    base = list(run.pop("overrides", ()))
    for value in values:
        for seed in seeds:
            result = run_scenario(scenario, seed=seed, overrides=[*base, (key, value)], **run)
            out.append({key: value, **result.summary, "seed": seed})
    return out


def recording_arrays(recording: str | Path | Recording, topic: str) -> dict[str, np.ndarray]:
    """The numeric fields of ``topic``'s messages (e.g. ``/contact``, ``/estimate``, ``/controller``) as
    numpy arrays, one element per message (per-sensor lists become a column each: ``normal_force_n``
    -> an (n, 2) array), a missing value NaN. Fields that are not numbers are left out."""
    rec = recording if isinstance(recording, Recording) else read_recording(recording)
    messages = rec.topic(topic)
    out: dict[str, np.ndarray] = {}
    for key in dict.fromkeys(k for m in messages for k in m):
        values = [m.get(key) for m in messages]
        sample = next((v for v in values if v is not None), None)
        if isinstance(sample, bool):
            out[key] = np.array([bool(v) for v in values])
            continue
        if not isinstance(sample, int | float | list):
            continue
        width = len(sample) if isinstance(sample, list) else None
        try:  # a missing value (e.g. cf before contact) is NaN
            arr = np.array(
                [v if v is not None else ([math.nan] * width if width else math.nan) for v in values],
                dtype=np.float64,
            )
        except (TypeError, ValueError):
            continue
        if arr.ndim <= 2:
            out[key] = arr
    return out


def recording_frame(recording: str | Path | Recording, topic: str) -> Any:
    """:func:`recording_arrays` as a pandas DataFrame (pandas is not a dependency: ``ImportError`` with
    a hint without it); a per-sensor field becomes one column per sensor (``normal_force_n_0``, ...)."""
    try:
        import pandas as pd
    except ImportError as e:
        raise ImportError(
            "recording_frame needs pandas (pip install pandas); recording_arrays does not"
        ) from e
    cols: dict[str, Any] = {}
    for key, arr in recording_arrays(recording, topic).items():
        if arr.ndim == 1:
            cols[key] = arr
        else:
            for j in range(arr.shape[1]):
                cols[f"{key}_{j}"] = arr[:, j]
    return pd.DataFrame(cols)
