"""Record a run, then read the recording back into numpy arrays (and a pandas DataFrame if pandas is
installed): the same file Foxglove or `python -m twin replay` opens.

    python examples/read_recording.py [--out run.mcap]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from twin.api import read_recording, recording_arrays, recording_frame, run_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "example_run.mcap")
    args = ap.parse_args()

    run_scenario("pick_cup", duration_s=5.0, record=args.out)
    rec = read_recording(args.out)
    run = rec.run
    print(f"{args.out}: {rec.n_ticks} ticks, run metadata: scenario {run['scenario']}, seed {run['seed']}")

    contact = recording_arrays(rec, "/contact")
    fn = contact["normal_force_n"]  # one value per tick: the grasp's F_n
    print(f"/contact: {len(fn)} messages; F_n peak {fn.max():.2f} N, at the end {fn[-1]:.2f} N")
    est = recording_arrays(rec, "/estimate")
    print(f"/estimate: mu-hat from {est['mean'][0]:.3f} to {est['mean'][-1]:.3f}")

    try:
        frame = recording_frame(rec, "/controller")
    except ImportError:
        print("(pandas is not installed: recording_frame skipped)")
    else:
        print(frame[["time_s", "cf", "cf_target", "dx_mm"]].describe().loc[["mean", "max"]])
        print("phases:", " -> ".join(dict.fromkeys(frame["phase"])))  # strings are kept too


if __name__ == "__main__":
    main()
