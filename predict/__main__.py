"""python -m predict replay|fit|bench|families: see docs/predict.md."""
from __future__ import annotations

import argparse
import sys

from .replay import ReplayError, add_arguments, replay


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m predict", description="delay-compensating predictors")
    sub = ap.add_subparsers(dest="cmd", required=True)
    rp = sub.add_parser("replay", help="run a predictor over a CSV of delayed samples")
    add_arguments(rp)
    fp = sub.add_parser("fit", help="fit a model's parameters to a CSV of delayed samples; prints TOML")
    fp.add_argument("input", help="CSV sample_time,arrival_time,value (as replay)")
    fp.add_argument("--model", default="motion", choices=("motion", "force", "contact"))
    fp.add_argument("--input", dest="u", default=None, help="CSV time,value: the known input (contact)")
    bp = sub.add_parser("bench", help="median us per observe+predict beside a plain numpy PF step")
    bp.add_argument("--reps", type=int, default=2000)
    bp.add_argument("--quick", action="store_true", help="few repetitions (smoke run)")
    from . import families
    families.add_arguments(sub.add_parser("families", help="score the defaults on random families of streams"))
    args = ap.parse_args(argv)
    if args.cmd == "families":
        return families.run(args)
    if args.cmd == "bench":
        from .bench import run
        run(reps=args.reps, quick=args.quick)
        return 0
    if args.cmd == "fit":
        from .replay import fit_main
        return fit_main(args)
    try:
        info = replay(args)
    except ReplayError as e:
        print(f"predict replay: error: {e}", file=sys.stderr)
        return 2
    dropped = info["dropped_nonfinite"]
    print(f"predict replay: wrote {info['rows']} rows to {args.out}"
          + (f"; dropped {dropped} input rows with a non-finite time or value" if dropped else "")
          + (f"; fitted {format_params(info['fitted'])}" if info.get("fitted") else ""))
    return 0


def format_params(p: dict) -> str:
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={getattr(v, 'spec', v)}" for k, v in p.items())


if __name__ == "__main__":
    from .cli import run
    run(main)
