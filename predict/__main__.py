"""python -m predict replay|bench: see docs/predict.md."""
from __future__ import annotations

import argparse
import sys

from .replay import ReplayError, add_arguments, replay


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m predict", description="delay-compensating predictors")
    sub = ap.add_subparsers(dest="cmd", required=True)
    rp = sub.add_parser("replay", help="run a predictor over a CSV of delayed samples")
    add_arguments(rp)
    bp = sub.add_parser("bench", help="median us per observe+predict beside a plain numpy PF step")
    bp.add_argument("--reps", type=int, default=2000)
    bp.add_argument("--quick", action="store_true", help="few repetitions (smoke run)")
    args = ap.parse_args(argv)
    if args.cmd == "bench":
        from .bench import run
        run(reps=args.reps, quick=args.quick)
        return 0
    try:
        n = replay(args)
    except ReplayError as e:
        print(f"predict replay: error: {e}", file=sys.stderr)
        return 2
    print(f"predict replay: wrote {n} rows to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
