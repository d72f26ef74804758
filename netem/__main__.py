"""python -m netem: the impairment proxy; `python -m netem bench`, `python -m netem keygen ...`."""
from __future__ import annotations

import argparse
import signal
import sys
import time

EPILOG = """\
impairment spec (tc netem syntax, per direction; see docs/netem.md):
  delay TIME [JITTER] [distribution uniform|normal|pareto|paretonormal|gamma|lognormal]
        [shape K] [corrtime TIME]         jitter law; corrtime = real correlation time
  trace FILE.csv                          replay (time_s, delay_ms) rows or a --record file
  loss P% | loss gemodel p [r [1-h [1-k]]]   Bernoulli / Gilbert-Elliott loss
  duplicate P%   reorder P% [gap N]   rate 10mbit [OVERHEAD]   limit PACKETS
  a bare time is microseconds and a bare number a percentage, as in tc.

examples:
  python -m netem --listen 127.0.0.1:6000 --upstream 127.0.0.1:5001 \\
      --both "delay 63ms 17ms distribution pareto loss 1% duplicate 0.1%"
  python -m netem --listen 127.0.0.1:6000 --upstream 127.0.0.1:5001 --preset lee2010 --record run.csv
  python -m netem --listen :6000 --upstream 10.0.0.2:5001 --up "delay 40ms loss gemodel 1% 30%" \\
      --down "delay 40ms rate 2mbit limit 50" --stats-interval 5 --seed 7
  python -m netem bench [--seconds 10]       precision benchmark
  python -m netem keygen FILE                write a link key (netem.link.keys)
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):          # one line, exit 2 (no usage dump)
        print(f"netem: error: {message} (see --help)", file=sys.stderr)
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    from netem.proxy.presets import PRESETS
    from netem.proxy.server import NAT_TIMEOUT
    p = _Parser(prog="python -m netem", formatter_class=argparse.RawDescriptionHelpFormatter,
                description="User-space UDP impairment proxy: delay, jitter, loss, duplication, "
                            "reordering and rate limits, seeded and precise.", epilog=EPILOG)
    p.add_argument("--listen", required=True, metavar="HOST:PORT",
                   help="address clients send to (as if it were the server); port 0 = ephemeral")
    p.add_argument("--upstream", required=True, metavar="HOST:PORT", help="the server to forward to")
    p.add_argument("--up", metavar="SPEC", help="impairments client -> upstream")
    p.add_argument("--down", metavar="SPEC", help="impairments upstream -> client")
    p.add_argument("--both", metavar="SPEC", help="impairments for both directions (--up/--down extend it)")
    p.add_argument("--preset", choices=sorted(PRESETS),
                   help="; ".join(f"{n}: {q.spec}" for n, q in PRESETS.items()).replace("%", "%%")
                   + " (lee2010 is shared; --up/--down/--both extend the preset)")
    p.add_argument("--shared", action="store_true",
                   help="both directions sample one delay process d(t) (needs corrtime or a trace)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    p.add_argument("--stats-interval", type=float, default=0.0, metavar="S",
                   help="print counters and percentiles every S seconds (0 = only at exit)")
    p.add_argument("--record", metavar="FILE", help="CSV, one row per datagram: " +
                   "direction,index,arrival_s,scheduled_s,departure_s,size,fate")
    p.add_argument("--realtime", action="store_true", help="ask for SCHED_FIFO (says so when not permitted)")
    p.add_argument("--duration", type=float, metavar="S", help="exit cleanly after S seconds")
    p.add_argument("--summary-json", metavar="FILE", help="write the exit statistics (counters, lateness) here")
    p.add_argument("--nat-timeout", type=float, default=NAT_TIMEOUT, metavar="S",
                   help=f"close a client's upstream socket after S seconds without a datagram either way "
                        f"(default {NAT_TIMEOUT:g}); a new client finding the table full closes the least "
                        f"recently used one")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["bench"]:
        from netem.proxy.bench import main as bench_main
        return bench_main(argv[1:])
    if argv[:1] == ["keygen"]:
        try:
            from netem.link.keys import main as keys_main
        except ImportError as e:
            print(f"netem: error: keygen is unavailable (netem.link.keys: {e})", file=sys.stderr)
            return 2
        return keys_main(argv[1:])
    args = build_parser().parse_args(argv)
    return serve(args)


def serve(args, on_datagram=None, on_exit=None) -> int:
    """Build the proxy from parsed arguments and run it until signalled or --duration.

    ``on_datagram`` is the proxy's per-datagram hook (dashboards.runs.proxy wires
    telemetry through it; netem itself stays free of telemetry); ``on_exit``
    is called with the summary dict at exit.
    """
    from netem.proxy.impair import make_paths
    from netem.link.pacing import tighten_timer_slack
    from netem.addresses import parse_addr
    from netem.proxy.server import Proxy
    try:
        if args.stats_interval < 0 or (args.duration is not None and args.duration <= 0):
            raise ValueError("--stats-interval and --duration must be positive")
        if not args.nat_timeout > 0:
            raise ValueError(f"--nat-timeout must be positive, got {args.nat_timeout:g}")
        listen = parse_addr(args.listen.replace("[]", ""), "listen", allow_zero=True) \
            if not args.listen.startswith(":") else parse_addr("0.0.0.0" + args.listen, "listen", True)
        upstream = parse_addr(args.upstream, "upstream")
        epoch = time.monotonic()
        up, down = make_paths(args.preset, args.up, args.down, args.both, args.shared, args.seed, epoch)
        proxy = Proxy(listen, upstream, up, down, record=args.record, epoch=epoch, on_datagram=on_datagram,
                      nat_timeout=args.nat_timeout)
    except (ValueError, OSError) as e:
        print(f"netem: error: {e}", file=sys.stderr)
        return 2
    tighten_timer_slack()
    if args.realtime:
        from netem.link.pacing import try_realtime
        print(f"netem: realtime: {try_realtime()}", flush=True)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: proxy.stop())
    h, port = proxy.address
    print(f"netem: listening on {h}:{port} -> upstream {upstream[0]}:{upstream[1]} seed {args.seed}"
          f"{' shared delay' if up.delay is down.delay else ''} | up: {_describe(up)} | down: {_describe(down)}",
          flush=True)
    print("netem: forwarding", flush=True)
    summary = proxy.run(args.duration, args.stats_interval or None)
    if summary is None:
        summary = proxy.summary()
    if args.summary_json:
        import json
        with open(args.summary_json, "w") as f:
            json.dump({"seed": args.seed, "epoch_monotonic_s": proxy.epoch, **summary}, f, indent=1)
    if on_exit is not None:
        on_exit(summary)
    return 0


def _describe(path) -> str:
    s = path.spec
    d = s.delay
    txt = f"trace {d.trace}" if d.trace else f"delay {d.mean * 1e3:g}ms {d.jitter * 1e3:g}ms {d.dist}"
    if d.corrtime:
        txt += f" corrtime {d.corrtime * 1e3:g}ms"
    if s.gemodel:
        txt += " loss gemodel " + " ".join(f"{v * 100:g}%" for v in s.gemodel)
    elif s.loss:
        txt += f" loss {s.loss * 100:g}%"
    for k in ("duplicate", "reorder"):
        if getattr(s, k):
            txt += f" {k} {getattr(s, k) * 100:g}%"
    if s.rate:
        txt += f" rate {s.rate:g}bit"
    return txt + f" limit {s.limit}"


if __name__ == "__main__":
    sys.exit(main())
