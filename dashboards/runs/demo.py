"""python -m dashboards demo: the whole system on loopback, one command.

Starts the recorder, the slave, the proxy and the master as separate
processes (exactly what a user starts in four terminals), runs the scenario,
stops them cleanly (SIGINT, then SIGTERM, then SIGKILL after bounded waits),
and writes ``<out>/<stamp>/`` with ``session.rrd``, ``metrics.json``,
``summary.md`` and each process's summary and log. Ports are free ephemeral
ports on 127.0.0.1; Zenoh runs peer to peer with the recorder listening.

``--seeds N`` runs N such demos on consecutive seeds into ``<out>/demos-<stamp>/`` and ends with
``demos.md``: each predictor against hold-last per seed and the mean, the live figure the docs quote
(live runs of one seed spread widely, so one demo says little).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from dashboards.runs.processes import Proc
from netem.addresses import free_port
from netem.link import runtime
from dashboards.viz.report import hold_ratios, run_markdown, seeds_markdown

STARTUP_TIMEOUT_S = 30.0


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m dashboards demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=runtime.positive_float, default=None,
                   help="seconds of teleoperation (default: the scenario's, 5 s for lee2010)")
    p.add_argument("--out", default="runs", help="parent directory of the run directory (default runs/)")
    p.add_argument("--scenario", default="lee2010", help="scenario name or TOML path (default lee2010)")
    p.add_argument("--preset", default="lee2010", help="netem preset (default lee2010)")
    p.add_argument("--impair", metavar="SPEC", help="netem spec for both directions instead of the preset, "
                   "e.g. 'delay 63ms 17ms distribution pareto loss 1%%'")
    p.add_argument("--slave-predictor", default="pf", choices=["pf", "kf", "ekf", "hold"])
    p.add_argument("--master-predictor", default="pf_contact", choices=["pf_contact", "pf", "kf", "ekf", "hold"])
    p.add_argument("--particles", type=runtime.particles_arg, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=runtime.positive_int, default=1, metavar="N",
                   help="run N demos, on seeds SEED ... SEED+N-1, one after another, and end with a table of "
                        "each predictor against hold-last per seed and their mean (written to demos.md)")
    runtime.add_calibrate_sides(p)
    p.add_argument("--no-record", action="store_true", help="skip the Zenoh recorder and the .rrd")
    p.add_argument("--snapshot", action="store_true", help="also render session.png from the recording")
    p.add_argument("--clock-sync", choices=["echo", "local"], default="echo",
                   help="master and slave: estimate each other's clock offset from the link's echoes (echo, "
                        "default, as between hosts) or trust the shared clock of this machine (local)")
    p.add_argument("--no-realtime", dest="realtime", action="store_false",
                   help="do not ask for SCHED_FIFO (by default proxy, slave and master ask for it and say "
                        "in their logs when it is not permitted; it cuts loop p99 from ~1 ms to tens of µs)")
    return p.parse_args(argv)


def check_inputs(args) -> None:
    """Reject a bad scenario or impairment here, in one line, before any process starts."""
    from master.scenario import load_scenario
    from netem.proxy.impair import make_paths
    try:
        load_scenario(args.scenario)
        make_paths(preset=None if args.impair else args.preset, both=args.impair, seed=args.seed)
    except (ValueError, OSError, KeyError) as exc:
        raise runtime.UsageError(str(exc).splitlines()[0] if str(exc) else repr(exc)) from None


def run(argv=None) -> int:
    args = parse_args(argv)
    check_inputs(args)
    if args.seeds == 1:
        return 0 if run_one(args) is not None else 1
    out = _new_dir(Path(args.out), "demos-")
    results = []
    for seed in range(args.seed, args.seed + args.seeds):
        result = run_one(argparse.Namespace(**{**vars(args), "seed": seed, "out": str(out)}), quiet=True)
        if result is None:
            print(f"error: the demo of seed {seed} failed (its logs are in {out}); stopping", file=sys.stderr)
            return 1
        results.append(result)
        r = hold_ratios(result["master"])
        print(f"seed {seed}: " + ", ".join(f"{n} {v:.3f}" for n, v in r.items() if n != "hold")
              + " × hold-last (force)", flush=True)
    md = f"# telepredict demos: {args.scenario}, seeds {args.seed}–{args.seed + args.seeds - 1}\n\n" \
         + seeds_markdown(results) + "\n"
    (out / "demos.md").write_text(md)
    runtime.write_json(str(out / "demos.json"), [{k: r[k] for k in ("run", "seed", "master", "slave")}
                                                 for r in results])
    print(md)
    return 0


def _new_dir(parent: Path, prefix: str = "") -> Path:
    """parent/<prefix><stamp>, made (with -2, -3 ... when two runs start in the same second)."""
    stamp = prefix + _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out, n = parent / stamp, 1
    while out.exists():
        n += 1
        out = parent / f"{stamp}-{n}"
    out.mkdir(parents=True)
    return out


def on_off(flag: bool) -> str:
    return "on" if flag else "off"


def run_one(args, quiet: bool = False) -> dict | None:
    """One demo on ``args.seed``: its result (what metrics.json holds), or None when it failed."""
    out = _new_dir(Path(args.out))
    run_id = out.name
    zenoh_ep = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    env = dict(os.environ, TELEPREDICT_RUN=run_id, TELEPREDICT_ZENOH_CONNECT=zenoh_ep, CI=os.environ.get("CI", "1"),
               PYTHONUNBUFFERED="1")
    py = sys.executable
    slave_port, proxy_port = free_port(), free_port()
    common = ["--seed", str(args.seed), "--particles", str(args.particles), "--scenario", args.scenario,
              "--run", run_id, "--clock-sync", args.clock_sync,
              *(["--realtime"] if args.realtime else [])]
    master_calibrates, slave_calibrates = runtime.calibrating_sides(args.calibrate)
    procs: list[Proc] = []
    print(f"telepredict demo (seed {args.seed}) → {out}", flush=True)
    try:
        if not args.no_record:
            rec = Proc("recorder", [py, "-m", "dashboards", "record", "--out", str(out / "session.rrd"),
                                    "--run", run_id, "--listen", zenoh_ep], out, env)
            procs.append(rec)
            rec.wait_for("recording", STARTUP_TIMEOUT_S)
        slave = Proc("slave", [py, "-m", "slave", "--listen", f"127.0.0.1:{slave_port}",
                               "--predictor", args.slave_predictor, "--summary-json", str(out / "slave.json"),
                               *common, "--calibrate", on_off(slave_calibrates),
                               *([] if not args.no_record else ["--no-telemetry"])], out, env)
        procs.append(slave)
        impair = ["--both", args.impair] if args.impair else ["--preset", args.preset]
        proxy = Proc("netem", [py, "-m", "dashboards", "proxy", "--listen", f"127.0.0.1:{proxy_port}",
                               "--upstream", f"127.0.0.1:{slave_port}", *impair, "--seed", str(args.seed),
                               "--record", str(out / "netem.csv"), "--run", run_id,
                               "--summary-json", str(out / "netem.json"), *(["--realtime"] if args.realtime else []),
                               *([] if not args.no_record else ["--no-telemetry"])], out, env)
        procs.append(proxy)
        slave.wait_for("listening on", STARTUP_TIMEOUT_S)
        proxy.wait_for("forwarding", STARTUP_TIMEOUT_S)
        master_argv = [py, "-m", "master", "--connect", f"127.0.0.1:{proxy_port}", "--loop", "closed",
                       "--predictor", args.master_predictor, "--slave-predictor", args.slave_predictor,
                       "--summary-json", str(out / "master.json"), *common, "--calibrate", on_off(master_calibrates),
                       *([] if not args.no_record else ["--no-telemetry"])]
        if args.duration:
            master_argv += ["--duration", str(args.duration)]
        master = Proc("master", master_argv, out, env)
        procs.append(master)
        if not quiet:
            print("running: recorder, slave, netem proxy, master (logs in the run directory) …", flush=True)
        budget = (args.duration or 60.0) + STARTUP_TIMEOUT_S + 30.0
        try:
            master.p.wait(budget)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"master did not finish within {budget:.0f} s; see {master.log_path}") from None
        if master.p.returncode != 0:
            raise RuntimeError(f"master exited with status {master.p.returncode}:\n{master.tail()}")
        time.sleep(0.3)                     # let the last force samples and telemetry land
    except RuntimeError as exc:
        for p in reversed(procs):
            p.shutdown(grace=3.0)
        print(f"error: {exc}", file=sys.stderr)
        return None
    finally:
        for name in ("slave", "netem", "recorder"):
            for p in procs:
                if p.name == name:
                    p.shutdown()
    return _finish(out, run_id, args, quiet)


def _finish(out: Path, run_id: str, args, quiet: bool) -> dict | None:
    try:
        master = json.loads((out / "master.json").read_text())
        slave = json.loads((out / "slave.json").read_text())
    except (OSError, ValueError) as exc:
        print(f"error: a process summary is missing or unreadable ({exc}); see the logs in {out}", file=sys.stderr)
        return None
    netem_stats = {}
    if (out / "netem.json").exists():
        netem_stats = json.loads((out / "netem.json").read_text())
    result = {"mode": "live", "run": run_id, "scenario": master.get("scenario"), "seed": args.seed,
              "particles": args.particles, "calibrate": args.calibrate, "duration_s": master.get("duration_s"),
              "master": master, "slave": slave, "netem": netem_stats,
              "recording": None if args.no_record else str(out / "session.rrd")}
    runtime.write_json(str(out / "metrics.json"), result)
    md = run_markdown(result)
    if not args.no_record:
        md += f"\nRecording: `{out / 'session.rrd'}` (open with `rerun {out / 'session.rrd'}`).\n"
    if args.snapshot and not args.no_record:
        from dashboards.viz.snapshot import snapshot
        try:
            snapshot(str(out / "session.rrd"), str(out / "session.png"))
            md += f"Snapshot: `{out / 'session.png'}`.\n"
        except Exception as exc:  # a missing viewer/driver must not lose the run
            md += f"Snapshot skipped: {exc}\n"
    (out / "summary.md").write_text(md)
    if not quiet:
        print(md)
    return result


def main(argv=None) -> int:
    return runtime.main_guard(run, argv)


if __name__ == "__main__":
    sys.exit(main())
