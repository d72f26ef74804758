"""python -m master --connect HOST:PORT: the haptic master process (live shell around master.core)."""
from __future__ import annotations

import argparse
import dataclasses
import logging
import socket
import sys


from dashboards import shell
from netem.pacing import Pacer, try_realtime

log = logging.getLogger("telepredict.master")

EXAMPLES = """examples:
  python -m master --connect 127.0.0.1:9000                # the proxy's --listen address
  python -m master --connect 127.0.0.1:9000 --duration 20 --predictor pf --summary-json master.json
"""


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m master", description=__doc__, epilog=EXAMPLES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", type=shell.address, required=True, metavar="HOST:PORT",
                   help="UDP address of the slave, or of the proxy in front of it")
    shell.add_common_args(p, "pf_contact", ["pf_contact", "pf", "kf", "ekf", "hold"])
    p.add_argument("--contact-input", choices=["command", "position"], default="command",
                   help="input u of the pf_contact force model: the slave's arm command as rebuilt from the "
                        "samples we sent (default) or this device's own position")
    p.add_argument("--slave-predictor", choices=["pf", "kf", "ekf", "hold"], default="pf",
                   help="the slave's --predictor, so the command replica replays the right one (default pf)")
    return p.parse_args(argv)


def run(argv=None) -> int:
    args = parse_args(argv)
    shell.setup_logging(args.log_level, "master")
    from dashboards.live import RemoteStream, finish, put_diagnostics
    from master.core import MasterConfig, MasterCore
    from netem.link import Kind, Link, enlarge_rcvbuf

    sc = shell.load_scenario(args.scenario)
    key = shell.load_key(args.key_file)
    clock = shell.make_clock(args.clock_offset)
    host, port = args.connect
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    sock.bind(("::1" if family == socket.AF_INET6 else "127.0.0.1", 0) if host in ("127.0.0.1", "::1", "localhost")
              else ("", 0))
    sock.setblocking(False)
    rcvbuf = enlarge_rcvbuf(sock)         # a burst is counted by the link, not dropped by the kernel
    # echoes arrive with every force datagram (1 kHz): 4096 of them span ~4 s, enough for the
    # min-RTT filter to find a symmetric exchange (docs/link.md)
    link = Link(sock, peer=(host, port), key=key, clock_ns=clock, sync_window=4096,
                clock_sync=args.clock_sync)
    duration = args.duration if args.duration is not None else float(sc.duration)
    if duration > sc.duration:                       # the operator's path is unrolled to sc.duration
        sc = dataclasses.replace(sc, duration=duration)
    t0 = clock() / 1e9
    core = MasterCore(sc, MasterConfig(predictor=args.predictor, particles=args.particles, seed=args.seed,
                                       motion_period=1.0 / sc.motion_rate, force_period=1.0 / sc.force_rate,
                                       motion_noise=None if args.no_noise else sc.noise["motion"].make(),
                                       contact_input=args.contact_input, command_blend=args.command_blend,
                                       slave_predictor=args.slave_predictor),
                      t0=t0)
    core.bank.warm_up()
    t0 = clock() / 1e9
    core.start(t0)
    log.info("sending to %s:%d from %s:%d (%s); scenario %s for %.1f s, predictor %s, seed %d",
             host, port, *sock.getsockname()[:2], "authenticated" if key else "no key: replies from other addresses are rejected",
             sc.name, duration, args.predictor, args.seed)
    if args.realtime:
        log.info(try_realtime())
    tel = shell.make_telemetry(args, "master")
    tel.event("config", {"process": "master", "scenario": sc.name, "seed": args.seed,
                         "predictor": args.predictor, "particles": args.particles, "duration": duration,
                         "t0": core.t0})
    stop = shell.StopFlag()
    pacer = Pacer(1.0 / core.cfg.dt, clock=clock)
    stream = RemoteStream(Kind.FORCE, "force", log, peer="slave", on_restart=core.reset_session)
    sent = 0
    end_ns = int((t0 + duration) * 1e9)
    for _ in range(3):          # announce the session (the slave accepts a restarted master at once)
        link.hello()
    try:
        while not stop.stop and clock() < end_ns:
            tick_ns = pacer.wait()
            now_ns = clock()
            now = now_ns / 1e9
            for t_s, msg in stream.poll(link, now, tel):
                core.on_force(t_s, now, msg.values, msg.truth)
                if link.forward_delay_ns is not None:     # the echo: our motion's delay to the slave
                    core.on_forward_delay(link.forward_delay_ns / 1e9)
            motion, rendered = core.tick(now)
            t = now
            if motion is not None:
                link.send(Kind.MOTION, motion[0], sample_time_ns=now_ns, truth=motion[1])
                sent += 1
                tel.put("motion/sent", t, motion[0])
            tel.put("motion/true", t, core.pose)
            tel.put("device/position", t, core.device_pos)
            tel.put("force/rendered", t, rendered)
            tel.put("force/input", t, core.contact_u)
            for name, est in core.last_predictions.items():
                tel.put(f"force/pred/{name}", t, est)
            tel.put("loop/period_error_us", t, (now_ns - tick_ns) / 1e3)
            if pacer.k % 20 == 0:
                put_diagnostics(tel, t, link, core.bank, args.predictor)
    finally:
        link.bye()
        summary = core.summary()
        summary["device"] = {**core.device.counters, "peak_force_n": core.device.peak_force,
                             "continuous_force_n": core.device.continuous_force,
                             "max_rendered_n": core.max_rendered}
        summary["duration_s"] = duration
        summary = finish(summary, pacer=pacer, stop=stop, stream=stream, link=link, bank=core.bank, sent=sent,
                         sock=sock, rcvbuf=rcvbuf, tel=tel, args=args, scenario=sc.name)
        log.info("stopped (%s); %d motion samples sent, %d force received",
                 stop.signal or "duration reached", sent, summary["samples"]["received"])
    return 0


def main(argv=None) -> int:
    return shell.main_guard(run, argv)


if __name__ == "__main__":
    sys.exit(main())
