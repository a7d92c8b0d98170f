"""The dashboard in a real browser (Debian chromium + playwright): every panel is there, its data
changes over time, and a control (cf_target) changes what the loop does."""

from __future__ import annotations

import threading
import time

import pytest
from browser import browser_page, require_browser

from twin.backend import make_backend
from twin.dashboard import PANELS, Dashboard
from twin.runner import Runner
from twin.scenario import backend_config, parse_scenario

LONG_HOLD = {
    "name": "dashboard_hold",
    "object": "cup",
    "duration_s": 300,  # stopped by the test; long enough for a slow browser on a busy machine
    "steps": [
        {"phase": "reach", "timeout_s": 8},
        {"phase": "load", "timeout_s": 3, "arm": {"moves": [{"to": [0, 0, 0.002], "speed": 0.01}]}},
        {"phase": "lift", "arm": {"moves": [{"to": [0, 0, 0.05], "speed": 0.1}]}},
        {"phase": "hold", "duration_s": 280},
        {"phase": "release", "duration_s": 1},
    ],
}

CHARTS_JS = """() => {
  const reg = (window.__viserTestpoints || {}).uplots || {};
  const out = {};
  for (const k of Object.keys(reg)) {
    const c = reg[k].chart;
    const t = c.root.querySelector('.u-title');
    const title = t ? t.textContent : k;
    out[title] = {n: c.data[0].length, last: c.data.map(s => s[s.length - 1]), created: reg[k].createCount};
  }
  return out;
}"""


@pytest.fixture
def live(tmp_path):
    require_browser()
    scenario = parse_scenario(LONG_HOLD)
    backend = make_backend("sim")
    backend.configure(backend_config(scenario, seed=0, headless=True))
    dash = Dashboard(port=0)
    snaps = []

    def sink(s):
        snaps.append(s)
        dash.publish(s)

    runner = Runner(backend, scenario, pacing="realtime", sinks=[sink], commands=dash.commands)
    thread = threading.Thread(target=runner.run, daemon=True)
    thread.start()
    try:
        yield dash, runner, snaps, tmp_path
    finally:
        runner.stop_requested = True
        thread.join(timeout=10)
        backend.close()
        dash.close()


def _wait(pred, timeout_s):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return True
        time.sleep(0.1)
    return False


def test_every_panel_is_live_and_cf_target_changes_the_loop(live):
    dash, _runner, snaps, tmp = live
    with browser_page(dash.url) as page:
        assert _wait(lambda: len(page.evaluate(CHARTS_JS)) >= 5, 20), "the uPlot charts did not appear"
        for title in PANELS:
            assert page.get_by_text(title, exact=False).count() >= 1, f"panel {title!r} missing"
        assert (
            page.get_by_text("left pad |f|").count() >= 1 and page.get_by_text("right pad |f|").count() >= 1
        )
        # the heat maps' legend: a fixed, labelled scale and the peak of the present frame
        assert page.get_by_text("|f| per taxel").count() >= 1
        assert _wait(lambda: page.get_by_text("peak now", exact=False).count() >= 1, 10), "no field legend"
        first = page.evaluate(CHARTS_JS)
        time.sleep(1.5)
        second = page.evaluate(CHARTS_JS)
        for title in PANELS[1:6]:
            assert title in second, f"chart {title!r} not registered"
            if title == "particle histogram":
                continue  # fixed bins; its values change, its length does not
            # the time axis moves on (the history holds the last 20 s, so its length saturates)
            assert second[title]["last"][0] > first[title]["last"][0], f"chart {title!r} did not move on"
        page.screenshot(path=str(tmp / "dashboard_running.png"))

        # wait for the hold, then raise cf_target (more margin) from the page: the loop must close in
        last = lambda: (snaps[-1].phase, round(snaps[-1].time_s, 1)) if snaps else None  # noqa: E731
        assert _wait(lambda: snaps and snaps[-1].phase == "hold", 20), f"never reached hold: {last()}"
        time.sleep(1.0)
        before = snaps[-1]
        box = page.get_by_label("cf_target")
        box.fill("0.85")
        box.press("Enter")
        reached = _wait(lambda: snaps[-1].cf_target == pytest.approx(0.85), 5)
        assert reached, "cf_target never reached the loop"
        changed = next(s for s in snaps if s.cf_target == pytest.approx(0.85))
        time.sleep(1.0)
        after_ticks = [s for s in snaps if s.tick > changed.tick]
        # a larger margin means a firmer grip: at least one register count more, and more force
        counts = max(s.output.command.position for s in after_ticks) - before.output.command.position
        assert counts >= 1, f"the gripper did not close after cf_target 0.25 -> 0.85 ({counts} counts)"
        assert max(s.contact.normal_force_n for s in after_ticks) > before.contact.normal_force_n + 0.1
        assert any(e.startswith("command:cf_target=0.85") for s in [*after_ticks, changed] for e in s.events)
        page.screenshot(path=str(tmp / "dashboard_after_cf_target.png"))
    assert dash.frames_drawn > 10


def test_read_only_dashboard_has_no_controls(tmp_path):
    require_browser()
    dash = Dashboard(port=0, read_only=True, show_3d=False)
    try:
        with browser_page(dash.url) as page:
            assert _wait(lambda: page.get_by_text("status").count() >= 1, 15)
            time.sleep(1.0)
            assert page.get_by_text("cf_target").count() == 0
            assert page.get_by_role("button", name="reset").count() == 0
    finally:
        dash.close()
