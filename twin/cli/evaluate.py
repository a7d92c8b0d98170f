"""``python -m twin evaluate``: a suite of randomized trials for each method, in parallel::

    python -m twin evaluate --suite smoke                    # local process pool, os.cpu_count() workers
    python -m twin evaluate --suite standard --workers 2 --out out/eval/standard
    python -m twin evaluate --suite smoke --ray local        # a local Ray instance (pip install '.[ray]')
    python -m twin evaluate --suite standard --seeds 11 12 13   # held out: one run per master seed

The outputs are described in :mod:`twin.evaluation.run`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from msgspec.structs import replace

from twin.cliargs import int_in, output_dir, seed
from twin.errors import TwinError
from twin.evaluation.run import check_seeds, run_seeds, run_suite
from twin.evaluation.suite import MAX_TRIALS, load_suite

__all__ = ["cmd_evaluate", "register_cli"]


def cmd_evaluate(args: argparse.Namespace) -> int:
    suite = load_suite(args.suite)
    tuning = suite.tuning_seed
    if args.trials is not None:
        suite = replace(suite, trials=args.trials)
    if args.seeds is not None:
        check_seeds(args.seeds)
    if args.seed is not None:
        suite = replace(suite, seed=args.seed)
    if args.out:
        out = args.out
    else:
        try:
            out = output_dir(str(Path("out") / "eval" / suite.name))
        except argparse.ArgumentTypeError as e:
            raise TwinError(f"the default output folder: {e}; pass --out") from None
    common: dict[str, Any] = {
        "out": out, "workers": args.workers, "ray_address": args.ray, "ray_pip": args.ray_pip,
        "figures": not args.no_figures,
        "progress": not args.quiet, "plugins": list(args.plugin),
    }  # fmt: skip
    if args.seeds:
        res = run_seeds(suite, args.seeds, **common)
    else:
        res = run_suite(suite, tuning_seed=tuning, **common)
    if not args.quiet:
        from twin.evaluation.report import terminal_table

        print(terminal_table(res.summaries), end="")
        print(f"every column: {out / 'summary.md'}")
        for p in res.files:
            print(f"wrote {p}")
    errors = res.meta["errors"]
    if errors:
        print(f"{len(errors)} run(s) failed; first: {errors[0]['error']}", file=sys.stderr)
    return 1 if errors and args.strict else 0


def register_cli(subparsers: Any) -> None:
    """Add ``evaluate`` to ``python -m twin`` (called by twin.cli)."""
    e = subparsers.add_parser("evaluate", help="run an evaluation suite (randomized trials x methods)")
    e.add_argument(
        "--suite", default="smoke", help="a suite name in twin/suites/ or a YAML path; default smoke"
    )
    e.add_argument(
        "--out", metavar="DIR", type=output_dir, help="output directory (default out/eval/<suite>)"
    )
    e.add_argument(
        "--workers", type=int_in(1, 256), default=None, help="parallel workers (default os.cpu_count())"
    )
    e.add_argument(
        "--ray", metavar="ADDRESS", default=None,
        help="run the trials as Ray tasks on this cluster address, or 'local' to start a local instance; "
             "the project's code goes to the workers, and each node is checked to run it first",
    )  # fmt: skip
    e.add_argument(
        "--ray-pip", action="store_true",
        help="with --ray: have Ray install the driver's versions of the dependencies on each node",
    )  # fmt: skip
    e.add_argument(
        "--trials", type=int_in(1, MAX_TRIALS), default=None, help="override the suite's trial count"
    )
    seeds = e.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=seed, default=None, help="override the suite's master seed")
    seeds.add_argument(
        "--seeds", type=seed, nargs="+", metavar="SEED", default=None,
        help="run the suite once per master seed (outputs in <out>/seed<k>/) and pool them in <out>/; "
        "on a suite the stacks were tuned on (standard, smoke) its own seed is the tuning seed and the "
        "others are held out",
    )  # fmt: skip
    e.add_argument("--no-figures", action="store_true", help="skip the paper-figure runs and plots")
    e.add_argument("--strict", action="store_true", help="exit 1 if any run raised")
    e.add_argument("-q", "--quiet", action="store_true", help="no progress line, no table")
    e.set_defaults(func=cmd_evaluate)
