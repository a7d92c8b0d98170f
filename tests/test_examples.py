"""Every script in examples/ runs, from a directory of its own, and prints what it promises."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
EXPECT = {
    "run_scenario.py": ["pick_cup: held True", "phases: reach -> load -> lift -> hold"],
    "read_recording.py": ["150 ticks", "/contact: 150 messages", "mean"],
    "custom_controller.py": [
        "field / catch",
        "wide_noise / cautious  held True",
        "wide_noise/cautious    2 trials",  # evaluated by the worker processes too
    ],
    "sweep.py": ["| grasp.cf_target | seed | held |", "| 0.4 | 0 | True |"],
    "gym_policy.py": ["chosen: closes only, cf target 0.25", "on held-out trials (100, 101, 102), 0 dropped",
                      "policy:controllers.policy:cf_policy"],
}


def test_every_example_is_checked() -> None:
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(EXPECT)


@pytest.mark.parametrize("name", sorted(EXPECT))
def test_example_runs(name: str, tmp_path: Path) -> None:
    args = [sys.executable, str(EXAMPLES / name)]
    if name == "read_recording.py":
        args += ["--out", str(tmp_path / "run.mcap")]
    r = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    for text in EXPECT[name]:
        assert text in r.stdout, (text, r.stdout)
