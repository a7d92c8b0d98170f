"""The Python API: run a scenario on the twin, sweep a parameter, run an evaluation suite, read a recording
into arrays, and add a controller or an observation model of your own (docs/api.md; examples/ has a script
for each).

Everything here is what the command line does, without it: ``run_scenario`` is ``python -m twin run
--fast --headless``, ``sweep`` runs it once per value of one ``--set`` key, ``evaluate`` is ``python -m
twin evaluate``, ``read_recording`` is what ``python -m twin replay`` reads. The closed loop itself
(:class:`twin.runner.Runner`) takes any backend. The stack is the recommended one (field / catch) unless
``estimator`` and ``controller`` say otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controllers import register_observation_model
from twin.estimators import RECOMMENDED_STACK, register_controller
from twin.recording.reader import Recording, read_recording
from twin.runner import RunResult

__all__ = [
    "Recording",
    "RunResult",
    "evaluate",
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
    estimator: str = RECOMMENDED_STACK[0],
    controller: str = RECOMMENDED_STACK[1],
    seed: int | None = None,
    duration_s: float | None = None,
    overrides: Sequence[tuple[str, Any]] = (),
    record: str | Path | None = None,
    plugins: Sequence[str] = (),
) -> RunResult:
    """Run ``scenario`` (a packaged name, a YAML path or a :class:`~twin.scenario.Scenario`) on the
    headless twin as fast as it computes, with ``overrides`` (``--set`` pairs) applied to its file.
    The result's ``rows`` are the ticks (the trace's columns), ``summary`` the summary JSON's fields;
    ``record`` also writes an MCAP recording of the run; ``plugins`` are modules to import first
    (their controllers and models are then chosen by name, :mod:`twin.plugins`)."""
    from twin.plugins import load_plugins

    load_plugins(plugins)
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


def evaluate(
    suite: str | Path | Any = "smoke",
    *,
    seeds: Sequence[int] | None = None,
    seed: int | None = None,
    trials: int | None = None,
    workers: int | None = None,
    ray: str | None = None,
    out: str | Path | None = None,
    figures: bool = False,
    plugins: Sequence[str] = (),
    progress: bool = False,
) -> Any:
    """``python -m twin evaluate`` from Python: ``suite`` (a packaged name, a YAML path or a loaded
    :class:`~twin.evaluation.suite.Suite`) on ``workers`` processes (``ray``: a cluster address or
    ``"local"``), once per master seed of ``seeds`` (pooled) or at ``seed``; with ``out`` its files
    (trials.csv, summary.json, summary.md, and with ``figures`` the plots) are written there.

    Returns the :class:`~twin.evaluation.run.EvaluationResult`: ``rows`` (one per trial x method, the
    trials.csv columns), ``summaries`` (one per method, summary.json's), ``meta``. ``plugins`` are the
    modules the workers import first. A controller registered in your script reaches the workers when the
    registration stands at its top level and the evaluation is started under ``if __name__ ==
    "__main__":`` (the workers import the script); else the suite is refused before it starts.
    """
    from msgspec.structs import replace

    from twin.evaluation.run import run_seeds, run_suite
    from twin.evaluation.suite import Suite, load_suite
    from twin.plugins import load_plugins

    load_plugins(plugins)
    s = suite if isinstance(suite, Suite) else load_suite(suite)
    tuning = s.tuning_seed
    if trials is not None:
        s = replace(s, trials=int(trials))
    if seed is not None:
        s = replace(s, seed=int(seed))
    common: dict[str, Any] = {
        "out": None if out is None else Path(out), "workers": workers, "ray_address": ray, "figures": figures,
        "progress": progress, "plugins": list(plugins),
    }  # fmt: skip
    if seeds:
        return run_seeds(s, list(seeds), **common)
    return run_suite(s, tuning_seed=tuning, **common)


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


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    """One message's fields as flat columns: a mapping by its keys, a list of mappings or of numbers by
    index (``sensors_0_normal_force_n``, ``histogram_3``), anything else (a string, a list of strings such
    as ``events``) as it is."""
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}_{k}" if prefix else str(k), v, out)
    elif isinstance(value, list) and value and all(
        isinstance(v, dict) or (isinstance(v, int | float) and not isinstance(v, bool)) for v in value
    ):
        for i, v in enumerate(value):
            _flatten(f"{prefix}_{i}", v, out)
    else:
        out[prefix] = value


def recording_frame(recording: str | Path | Recording, topic: str) -> Any:
    """``topic``'s messages as a pandas DataFrame, one row per message and every field kept (pandas is not
    a dependency: ``ImportError`` with a hint without it).

    Numbers and booleans are columns as they are; strings (``/controller``'s ``phase``) and lists of
    strings (its ``events``) are object columns; a nested mapping is flattened by its keys
    (``/command``'s ``gripper`` -> ``gripper_POS``, ``gripper_SPE``, ``gripper_FOR``,
    ``gripper_width_mm``) and a list of mappings or numbers by index (``/contact``'s ``sensors`` ->
    ``sensors_0_normal_force_n``, ...; a per-sensor list ``normal_force_n`` -> ``normal_force_n_0``,
    ``normal_force_n_1``). A field a message lacks is missing (NaN or None) in its row."""
    try:
        import pandas as pd
    except ImportError as e:
        raise ImportError(
            "recording_frame needs pandas (pip install pandas); recording_arrays does not"
        ) from e
    rec = recording if isinstance(recording, Recording) else read_recording(recording)
    rows = []
    for m in rec.topic(topic):
        flat: dict[str, Any] = {}
        _flatten("", m, flat)
        rows.append(flat)
    return pd.DataFrame.from_records(rows)
