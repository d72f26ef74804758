"""python -m slave --listen HOST:PORT: the SCARA slave process (live shell around slave.core)."""
from __future__ import annotations

import argparse
import logging
import socket
import sys

import numpy as np

from dashboards import shell
from netem.pacing import Pacer, try_realtime

log = logging.getLogger("telepredict.slave")

EXAMPLES = """examples:
  python -m slave --listen 127.0.0.1:9001
  python -m slave --listen 0.0.0.0:9001 --key-file team.key --predictor pf --summary-json slave.json
"""


OBJECT_COLOURS = {"static_box": [200, 70, 60], "box": [80, 170, 90], "compliant": [90, 140, 220]}


def scene_event(world) -> dict:
    """The world's scene description plus the boxes/workspace the recorder draws (docs/telemetry.md)."""
    d = world.scene_description()
    boxes = []
    for o in d["objects"]:
        z0, z1 = o["z_range"]
        boxes.append({"name": o["name"], "center": [*o["center"], (z0 + z1) / 2],
                      "size": [*o["size"], z1 - z0], "color": OBJECT_COLOURS.get(o["kind"], [150, 150, 150])})
    arm = world.arm
    return {**d, "boxes": boxes,
            "workspace": {"r_min": arm.r_min, "r_max": arm.r_max, "z": d["table"]["z"]}}


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m slave", description=__doc__, epilog=EXAMPLES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--listen", type=shell.listen_address, required=True, metavar="HOST:PORT",
                   help="UDP address to receive motion on (the proxy's --upstream)")
    shell.add_common_args(p, "pf", ["pf", "kf", "ekf", "hold"])
    p.add_argument("--command-blend", type=shell.nonnegative_float, default=0.02, metavar="S",
                   help="spread each new sample's jump of the prediction over S seconds before it "
                        "reaches the arm (default 0.02 = one motion period; 0 = off)")
    p.add_argument("--hold-timeout", type=shell.positive_float, default=0.2, metavar="S",
                   help="safe-stop after this long without motion (default 0.2 s)")
    return p.parse_args(argv)


def run(argv=None) -> int:
    args = parse_args(argv)
    shell.setup_logging(args.log_level, "slave")
    from dashboards.live import Resync, SampleClock, delay_tracker, link_summary, run_loop_summary
    from master.scenario import load_scenario
    from netem.link import Kind, Link, enlarge_rcvbuf
    from slave.core import SlaveConfig, SlaveCore

    try:
        sc = load_scenario(args.scenario)
    except (ValueError, OSError) as exc:
        raise shell.UsageError(str(exc)) from None
    key = shell.load_key(args.key_file)
    clock = shell.make_clock(args.clock_offset)
    core = SlaveCore(SlaveConfig(scene=sc.scene, predictor=args.predictor, particles=args.particles,
                                 seed=args.seed, motion_period=1.0 / sc.motion_rate,
                                 hold_timeout=args.hold_timeout, command_blend=args.command_blend,
                                 force_noise=None if args.no_noise else sc.noise["force"].make()))
    core.bank.warm_up()
    sock = socket.socket(socket.AF_INET6 if ":" in args.listen[0] else socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(args.listen)
    except OSError as exc:
        raise shell.UsageError(f"cannot bind --listen {args.listen[0]}:{args.listen[1]}: {exc.strerror}") from None
    sock.setblocking(False)
    rcvbuf = enlarge_rcvbuf(sock)         # a burst is counted by the link, not dropped by the kernel
    link = Link(sock, peer=None, key=key, clock_ns=clock)
    log.info("listening on %s:%d (%s); scene %s, predictor %s, seed %d",
             *sock.getsockname()[:2], "authenticated" if key else "NO KEY: accepting the first peer only",
             sc.scene, args.predictor, args.seed)
    if args.realtime:
        log.info(try_realtime())
    tel = shell.make_telemetry(args, "slave")
    tel.event("scene", scene_event(core.world))
    tel.event("config", {"process": "slave", "scenario": sc.name, "seed": args.seed,
                         "predictor": args.predictor, "particles": args.particles})
    stop = shell.StopFlag()
    pacer = Pacer(1.0 / core.cfg.dt, clock=clock)
    delays = delay_tracker()
    sample_clock = SampleClock()
    received = 0
    sent = 0
    resync = Resync()
    unsynced = 0
    end_ns = None if args.duration is None else pacer.start_ns + int(args.duration * 1e9)
    try:
        while not stop.stop and (end_ns is None or clock() < end_ns):
            tick_ns = pacer.wait()
            now_ns = clock()
            now = now_ns / 1e9
            for msg in link.receive():
                if msg.kind != Kind.MOTION:
                    continue
                received += 1
                old = resync.session
                if resync.sample(link, msg, now):
                    log.info("master session changed (%x -> %x): predictors reset; resync %.1f ms",
                             old, msg.session, resync.events[-1]["resync_s"] * 1e3)
                    core.reset_session()
                    for _ in range(3):       # the master accepts the new session at once
                        link.hello()
                elif old is None:
                    for _ in range(3):
                        link.hello()
                if not link.synced:           # no clock-offset estimate yet: its time stamp
                    unsynced += 1             # cannot be put on our clock (a 3.7 s offset would
                    continue                  # make it look 3.7 s old): drop, count
                t_s = sample_clock.local(link, msg)
                delays.add(now - t_s)
                if now - t_s > 1.0 and delays.n < 50:
                    log.warning("motion sample %d is %.0f ms old (offset estimate %.1f ms, rtt %.1f ms)",
                                msg.seq, (now - t_s) * 1e3, link.offset_ns / 1e6, link.rtt_ns / 1e6)
                tel.put("link/delay_ms", now, (now - t_s) * 1e3)
                core.on_motion(t_s, now, msg.values, msg.truth)
                tel.put("motion/received", t_s, msg.values)
                if msg.truth is not None:
                    tel.put("motion/true", t_s, msg.truth)
            f_sent, f_true, st = core.tick(now)
            if link.peer is not None:
                link.send(Kind.FORCE, f_sent, sample_time_ns=now_ns, truth=f_true)
                sent += 1
            t = now
            if core.origin is None:        # no master yet: nothing to record (the recorder's t0 is
                continue                   # its first sample, which should be the master's start)
            tel.put("force/true", t, f_true)
            tel.put("force/sent", t, f_sent)
            tel.put("arm/joints", t, st.q)
            tel.put("arm/points", t, core.world.points())
            for name, est in core.last_predictions.items():
                tel.put(f"motion/pred/{name}", t, est)
            tel.put("loop/period_error_us", t, (now_ns - tick_ns) / 1e3)
            if pacer.k % 20 == 0:
                tel.put("link/rtt_ms", t, link.rtt_ns / 1e6 if link.rtt_ns is not None else np.nan)
                tel.put("link/offset_ms", t, link.offset_ns / 1e6 if link.offset_ns is not None else np.nan)
                d = core.bank.diagnostics(args.predictor) if args.predictor == "pf" else {}
                if d:
                    tel.put("pf/ess", t, d.get("ess", np.nan))
                    tel.put("pf/n", t, d.get("n_particles", np.nan))
    finally:
        if link.peer is not None:
            link.bye()
        summary = core.summary()
        summary.update(run_loop_summary(pacer, stop))
        summary["samples"] = {"sent": sent, **link_summary(link, core.bank, received)}
        summary["link"] = {"rejected": dict(link.rejected), **link.stats()}
        summary["delay_ms"] = delays.summary()
        summary["resync"] = resync.summary()
        summary["samples"]["unsynced"] = unsynced
        summary["socket"] = {"rcvbuf": rcvbuf, "local": list(sock.getsockname()[:2])}
        summary["seed"] = args.seed
        summary["scenario"] = sc.name
        tel.event("summary", summary)
        summary["telemetry"] = tel.stats()
        tel.close()
        sock.close()
        shell.write_json(args.summary_json, summary)
        log.info("stopped (%s); %d force samples sent, %d motion received",
                 stop.signal or "duration reached", sent, summary["samples"]["received"])
    return 0


def main(argv=None) -> int:
    return shell.main_guard(run, argv)


if __name__ == "__main__":
    sys.exit(main())
