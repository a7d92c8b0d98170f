"""Running the suite's tasks: in this process, on a local process pool, or as Ray tasks.

A task is a plain dict (picklable, JSON-able): ``{"kind": "trial", "trial": {...}, "method":
{...}, "suite": name}`` or ``{"kind": "figure", "scenario": name, "method": {...}, "seed": n}``.
Each worker keeps one twin (PyBullet DIRECT, one client per process) and reconfigures it for
every task, and returns a plain dict; an exception inside a task is returned as ``error`` and
does not stop the suite.
"""

from __future__ import annotations

import math
import os
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any

from twin.errors import brief

__all__ = ["Progress", "check_methods", "registered_names", "run_local", "run_ray", "run_task"]

#: row columns a figure task returns (the paper's figure needs no more)
FIGURE_COLUMNS = (
    "t_s", "phase", "fn_n", "mu_hat", "mu_ci_low", "mu_ci_high", "gt_mu", "gt_min_normal_force_n",
)  # fmt: skip


#: this worker's twin, kept between tasks: configuring it again replaces the object in the same
#: PyBullet world (SimWorld.reset) instead of building a new one
_WARM: dict[str, Any] = {}


def _warm_backend() -> Any:
    from twin.backend import LifecycleState, make_backend

    backend = _WARM.get("sim")
    if backend is None or backend.state is LifecycleState.FINALIZED:
        backend = _WARM["sim"] = make_backend("sim")
    return backend


def _run(scenario: Any, estimator: str, controller: str, seed: int) -> Any:
    from twin.runner import Runner
    from twin.scenario import backend_config

    backend = _warm_backend()
    try:
        config = backend_config(scenario, seed=seed, headless=True)
        # nothing a trial scores reads the arm's joint angles (the twin's arm is kinematic and
        # collides with nothing), so the twin skips their IK on every read
        config["update_arm_ik"] = False
        backend.configure(config)
        return Runner(backend, scenario, estimator=estimator, controller=controller, seed=seed).run()
    except BaseException:
        backend.close()  # a failed run leaves no state for the next task
        raise


def _clean(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if hasattr(x, "item"):
        return x.item()
    return x


def _load_plugins(modules: Sequence[str]) -> None:
    from twin.plugins import load_entry_points, load_plugins

    load_entry_points()
    load_plugins(modules)


def registered_names(plugins: Sequence[str] = ()) -> dict[str, list[str]]:
    """The estimators and controllers a worker knows once it has loaded ``plugins`` (the suite's
    check that every method can run there, before the suite starts)."""
    import twin.evaluation  # noqa: F401  (registers the references)
    from twin.estimators import CONTROLLERS, ESTIMATORS

    _load_plugins(plugins)
    return {"estimator": sorted(ESTIMATORS), "controller": sorted(CONTROLLERS)}


def check_methods(methods: Sequence[dict[str, Any]], known: dict[str, list[str]], where: str) -> None:
    """A one-line :class:`TwinError` for the first method whose estimator or controller ``known`` lacks."""
    from twin.errors import TwinError
    from twin.policy import is_policy_name

    for m in methods:
        for kind in ("estimator", "controller"):
            if kind == "controller" and is_policy_name(m[kind]):
                continue  # imported by name where it runs; the suite checked it loads
            if m[kind] not in known[kind]:
                raise TwinError(
                    f"the {kind} {brief(m[kind])} is not registered in {where}: register it at the top level "
                    "of an importable module and pass it with --plugin MODULE (twin.api.evaluate(plugins="
                    "...)), or at the top of your script, outside its `if __name__ == '__main__':` block"
                )


def run_task(task: dict[str, Any]) -> dict[str, Any]:
    """Run one task; never raises (an error is returned in ``error``)."""
    from twin.evaluation.metrics import trial_metrics
    from twin.evaluation.suite import Trial, build_scenario

    t0 = time.perf_counter()
    out: dict[str, Any] = {"kind": task["kind"], "key": task["key"], "pid": os.getpid(), "error": ""}
    method = task["method"]
    overrides = [(str(k), v) for k, v in method.get("set", [])]
    try:
        _load_plugins(task.get("plugins", ()))
        if task["kind"] == "trial":
            trial = Trial(**task["trial"])
            scenario = build_scenario(trial, suite_name=task["suite"], overrides=overrides)
            res = _run(scenario, method["estimator"], method["controller"], trial.seed)
            out["metrics"] = {k: _clean(v) for k, v in trial_metrics(res.rows, res.summary, trial).items()}
        elif task["kind"] == "figure":
            from twin.scenario import load_scenario

            scenario = load_scenario(task["scenario"], overrides)
            res = _run(scenario, method["estimator"], method["controller"], int(task["seed"]))
            out["trace"] = {c: [_clean(r.get(c)) for r in res.rows] for c in FIGURE_COLUMNS}
            out["summary"] = {k: _clean(v) for k, v in res.summary.items() if k not in ("events", "counters")}
        else:
            raise ValueError(f"unknown task kind {brief(task['kind'])}")
    except Exception as e:  # one bad trial must not stop the suite: report it
        out["error"] = f"{type(e).__name__}: {e}"
        out["traceback"] = traceback.format_exc(limit=6)
    out["task_wall_s"] = time.perf_counter() - t0
    return out


class Progress:
    """A progress line on stderr: ``[suite] 12/40 trials  0:35 elapsed, ~1:20 left``."""

    def __init__(self, label: str, total: int, *, enabled: bool = True) -> None:
        self.label, self.total, self.enabled = label, total, enabled
        self.done = 0
        self.errors = 0
        self.t0 = time.monotonic()
        self._tty = sys.stderr.isatty()
        self._last_pct = -1

    def update(self, result: dict[str, Any]) -> None:
        self.done += 1
        self.errors += bool(result.get("error"))
        if not self.enabled:
            return
        el = time.monotonic() - self.t0
        left = el / self.done * (self.total - self.done)
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(frac * 30)
        err = f", {self.errors} error(s)" if self.errors else ""
        msg = (
            f"[{self.label}] [{bar:<30}] {self.done}/{self.total} runs  "
            f"{el:5.0f} s elapsed, ~{left:4.0f} s left{err}"
        )
        pct = int(frac * 10)
        if self._tty:
            sys.stderr.write("\r" + msg)
        elif pct != self._last_pct or self.done == self.total:
            sys.stderr.write(msg + "\n")
        self._last_pct = pct
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self._tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


def run_local(
    tasks: Sequence[dict[str, Any]],
    *,
    workers: int,
    on_result: Callable[[dict[str, Any]], None] = lambda r: None,
) -> list[dict[str, Any]]:
    """Run the tasks; ``workers == 1`` in this process, else on a ProcessPoolExecutor (spawn)."""
    if workers <= 1:
        results = []
        for t in tasks:
            r = run_task(t)
            on_result(r)
            results.append(r)
        return results
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    from twin.errors import TwinError

    results = []
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            if tasks:  # a worker knows every method's names before any trial starts
                plugins = tasks[0].get("plugins", ())
                check_methods([t["method"] for t in tasks], pool.submit(registered_names, plugins).result(),
                              "the evaluation's worker processes")  # fmt: skip
            futures = [pool.submit(run_task, t) for t in tasks]
            for f in as_completed(futures):
                r = f.result()
                on_result(r)
                results.append(r)
    except BrokenProcessPool:
        raise TwinError(
            "an evaluation worker process died while starting or running (workers import the script that "
            "started the evaluation: a script needs its `if __name__ == '__main__':` guard; or run with "
            "workers=1 / --workers 1 to see the error in this process)"
        ) from None
    return results


def run_ray(
    tasks: Sequence[dict[str, Any]],
    *,
    address: str,
    workers: int | None = None,
    on_result: Callable[[dict[str, Any]], None] = lambda r: None,
    pip: bool = False,
    checks: list[dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Run the tasks as Ray tasks: on the cluster at ``address``, or ``"local"`` to start a local
    instance (``workers`` CPUs) for the duration of the call. The project's code goes to the workers
    with the tasks, and every node with CPUs is checked first to import it and the driver's versions of
    the dependencies (:mod:`twin.evaluation.ray_env`; ``pip``: have Ray install them on each node).
    ``checks`` collects each node's report."""
    import tempfile
    from pathlib import Path

    from twin.errors import TwinError
    from twin.evaluation import ray_env

    try:
        import ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy
    except ModuleNotFoundError:
        raise TwinError(
            "--ray needs Ray, an optional extra: pip install 'gentle-grasp[ray]' "
            "(or pip install 'ray[default]')"
        ) from None
    stage = tempfile.TemporaryDirectory(prefix="gentle_grasp_ray_")
    started = False
    try:
        dirs = ray_env.stage_code(Path(stage.name))
        fingerprint = ray_env.code_fingerprint(dirs)
        pins = ray_env.dependency_pins()
        if not ray.is_initialized():  # the job's runtime environment ships the staged code to every worker
            kw: dict[str, Any] = {"ignore_reinit_error": True, "log_to_driver": False,
                                  "runtime_env": ray_env.runtime_env(dirs, pins, pip=pip)}  # fmt: skip
            if address == "local":
                kw.update(num_cpus=workers or os.cpu_count(), include_dashboard=False)
            else:
                kw["address"] = address
            try:
                ray.init(**kw)
            except Exception as e:  # connection refused, bad address, cannot start a local instance
                raise TwinError(
                    f"--ray {brief(address, quote=False)}: could not start/connect to Ray: "
                    f"{type(e).__name__}: {brief(str(e), limit=300, quote=False)}"
                ) from None
            started = True
        ray.cloudpickle.register_pickle_by_value(ray_env)  # a worker need not import twin to report
        try:
            report = ray.remote(num_cpus=1, max_retries=0)(ray_env.worker_report)
            nodes = [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0)]
            on = [NodeAffinitySchedulingStrategy(n["NodeID"], soft=False) for n in nodes]
            refs = [report.options(scheduling_strategy=strategy).remote(pins) for strategy in on]
            reports = ray.get(refs)
        finally:
            ray.cloudpickle.unregister_pickle_by_value(ray_env)
        bad = []
        for node, r in zip(nodes, reports, strict=True):
            r["problems"] = ray_env.mismatches(r, fingerprint, pins)
            if checks is not None:
                checks.append(r)
            if r["problems"]:
                bad.append(f"node {node.get('NodeManagerAddress', '?')} ({r['python']}): "
                           + "; ".join(r["problems"][:4]))  # fmt: skip
        if bad:
            hint = "" if pip else " (--ray-pip asks Ray to install the driver's versions)"
            if not started:
                hint += "; Ray was initialized before the evaluation, without its runtime environment"
            why = " | ".join(bad[:4])
            raise TwinError(f"the Ray workers cannot run the driver's evaluation: {why}{hint}")
        if tasks:
            plugins = tasks[0].get("plugins", ())
            names: Any = ray.remote(num_cpus=1)(registered_names)
            check_methods([t["method"] for t in tasks], ray.get(names.remote(plugins)), "the Ray workers")
        remote = ray.remote(num_cpus=1, max_retries=1)(run_task)
        pending = [remote.remote(t) for t in tasks]
        results = []
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                r = ray.get(ref)
                on_result(r)
                results.append(r)
        return results
    finally:
        if started:
            ray.shutdown()
        stage.cleanup()
