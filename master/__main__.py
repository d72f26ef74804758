"""python -m master --connect HOST:PORT: the haptic master process (live shell around master.core)."""
from __future__ import annotations

import argparse
import dataclasses
import logging
import socket
import sys


from netem.link import runtime
from netem.link.pacing import Pacer, try_realtime

log = logging.getLogger("telepredict.master")

EXAMPLES = """examples:
  python -m master --connect 127.0.0.1:9000                # the proxy's --listen address
  python -m master --connect 127.0.0.1:9000 --duration 20 --predictor pf --summary-json master.json
  python -m master --connect 127.0.0.1:9000 --loop closed --render tdpa   # the force pushes the hand back
"""


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m master", description=__doc__, epilog=EXAMPLES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", type=runtime.address, required=True, metavar="HOST:PORT",
                   help="UDP address of the slave, or of the proxy in front of it")
    runtime.add_common_args(p, "pf_contact", ["pf_contact", "pf", "kf", "ekf", "hold"])
    p.add_argument("--contact-input", choices=["command", "position"], default="command",
                   help="input u of the pf_contact force model: the slave's arm command as rebuilt from the "
                        "samples we sent (default) or this device's own position")
    p.add_argument("--slave-predictor", choices=["pf", "kf", "ekf", "hold"], default="pf",
                   help="the slave's --predictor, so the command replica replays the right one (default pf)")
    from master.render import METHODS
    p.add_argument("--render", choices=METHODS, default=None,
                   help="how the force reaches the hand: none (the newest delayed sample), pf (the predictor in "
                        "charge), tdpa (none through a time-domain passivity controller), mmt (the contact "
                        "model at the hand's position); default: the scenario's [render] method, else pf")
    p.add_argument("--loop", choices=["scenario", "open", "closed"], default="scenario",
                   help="closed: the rendered force pushes the operator's hand (mass-spring-damper); open: the "
                        "hand follows its path whatever is rendered (the paper's tables); default: the "
                        "scenario's [operator.hand] enabled (lee2010: open)")
    p.add_argument("--connect-timeout", type=runtime.positive_float, default=10.0, metavar="S",
                   help="wait at most S seconds for the slave to answer before the operator starts "
                        "(default 10; the link keeps trying afterwards)")
    return p.parse_args(argv)


def publish(tel, t: float, core, rendered, motion) -> None:
    """The master's telemetry of one tick (docs/telemetry.md)."""
    if motion is not None:
        tel.put("motion/sent", t, motion[0])
    tel.put("motion/true", t, core.pose)
    tel.put("device/position", t, core.device_pos)
    tel.put("force/rendered", t, rendered)
    tel.put("force/input", t, core.contact_u)
    for name, est in core.last_predictions.items():
        tel.put(f"force/pred/{name}", t, est)
    if core.loop is not None:                     # the closed loop (docs/telemetry.md)
        tel.put("hand/intent", t, core.intent)
        tel.put("hand/deviation", t, core.hand_deviation)
        tel.put("port/energy", t, (core.loop.po.energy,))
    if core.cfg.render == "tdpa":
        tel.put("render/damping", t, (core.renderer.alpha,))


def run(argv=None) -> int:
    args = parse_args(argv)
    from dashboards import telemetry
    from master.core import DEFAULT_MODEL_PARAMS, MasterConfig, MasterCore
    from master.scenario import load_scenario
    from netem.link.session import Kind, Link, enlarge_rcvbuf
    from predict.replay import with_param_files
    from netem.link.stream import RemoteStream

    sc, key, clock = runtime.start(args, "master", load_scenario)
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
    core = MasterCore(sc, MasterConfig.from_scenario(
        sc, noise=not args.no_noise, predictor=args.predictor, particles=args.particles, seed=args.seed,
        contact_input=args.contact_input, command_blend=args.command_blend,
        slave_predictor=args.slave_predictor, render=args.render,
        closed_loop=None if args.loop == "scenario" else args.loop == "closed",
        calibrate=runtime.calibration(args.calibrate),
        model_params=runtime.checked(with_param_files, DEFAULT_MODEL_PARAMS, args.params)), t0=t0)
    core.bank.warm_up()
    log.info("sending to %s:%d from %s:%d (%s); scenario %s for %.1f s, predictor %s, seed %d",
             host, port, *sock.getsockname()[:2], "authenticated" if key else "no key: replies from other addresses are rejected",
             sc.name, duration, args.predictor, args.seed)
    log.info("%s loop, render %s; calibrating %s; the command replica follows the motion model the slave "
             "announces", "closed" if core.closed_loop else "open", core.cfg.render, args.calibrate)
    # the telemetry session before the link: opening it takes up to ~1 s, and the slave streams from
    # the handshake on, so its force samples would queue in our socket for that long before the first tick
    tel = telemetry.from_args(args, "master")
    if not runtime.connect(link, args.connect_timeout):
        log.warning("no answer from %s:%d within %.0f s; starting anyway (the link keeps trying)",
                    host, port, args.connect_timeout)
    t0 = clock() / 1e9
    core.start(t0)
    if args.realtime:
        log.info(try_realtime())
    tel.event("config", {"process": "master", "scenario": sc.name, "seed": args.seed,
                         "predictor": args.predictor, "particles": args.particles, "duration": duration,
                         "t0": core.t0, "render": core.cfg.render, "closed_loop": core.closed_loop})
    stop = runtime.StopFlag()
    pacer = Pacer(1.0 / core.cfg.dt, clock=clock)
    stream = RemoteStream(Kind.FORCE, "force", log, peer="slave", on_restart=core.reset_session,
                          others={Kind.MODEL: lambda msg: core.on_slave_model(msg.values)})
    sent = 0

    def on_sample(t_s, now, msg):
        core.on_force(t_s, now, msg.values, msg.truth)
        if link.forward_delay_ns is not None:     # the echo: our motion's delay to the slave
            core.on_forward_delay(link.forward_delay_ns / 1e9)

    def on_tick(now_ns, now):
        nonlocal sent
        motion, rendered = core.tick(now)
        if motion is not None and link.send(Kind.MOTION, motion[0], sample_time_ns=now_ns, truth=motion[1]):
            sent += 1
        publish(tel, now, core, rendered, motion)
        return True

    try:
        runtime.run_loop(clock=clock, pacer=pacer, stop=stop, link=link, stream=stream, tel=tel,
                         end_ns=int((t0 + duration) * 1e9), on_sample=on_sample, on_tick=on_tick,
                         diagnostics=lambda t: runtime.put_diagnostics(tel, t, link, core.bank, args.predictor))
    finally:
        link.bye()
        summary = core.summary()
        summary["device"] = {**core.device.counters, "peak_force_n": core.device.peak_force,
                             "continuous_force_n": core.device.continuous_force,
                             "max_rendered_n": core.max_rendered}
        summary["duration_s"] = duration
        summary["t0_monotonic_s"] = core.t0 - args.clock_offset   # where the run starts on the proxy's clock
        summary = runtime.finish(summary, pacer=pacer, stop=stop, stream=stream, link=link, bank=core.bank,
                                 sent=sent, sock=sock, rcvbuf=rcvbuf, tel=tel, args=args, scenario=sc.name)
        log.info("stopped (%s); %d motion samples sent, %d force received",
                 stop.signal or "duration reached", sent, summary["samples"]["received"])
    return 0


def main(argv=None) -> int:
    from dashboards.telemetry import TelemetryUnavailable
    return runtime.main_guard(run, argv, usage_errors=(TelemetryUnavailable,))


if __name__ == "__main__":
    sys.exit(main())
