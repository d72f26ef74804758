"""python -m slave --listen HOST:PORT: the SCARA slave process (live shell around slave.core)."""
from __future__ import annotations

import argparse
import logging
import socket
import sys


from netem.link import runtime
from netem.link.pacing import Pacer, try_realtime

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
    pts = [float(v) for v in world.points()]
    lines = [{"name": "arm_home", "points": [pts[0:3], pts[3:6], pts[6:9]]}]    # base, elbow, tip at rest
    return {**d, "boxes": boxes, "lines": lines,
            "workspace": {"r_min": arm.r_min, "r_max": arm.r_max, "z": d["table"]["z"]}}


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m slave", description=__doc__, epilog=EXAMPLES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--listen", type=runtime.listen_address, required=True, metavar="HOST:PORT",
                   help="UDP address to receive motion on (the proxy's --upstream)")
    runtime.add_common_args(p, "pf", ["pf", "kf", "ekf", "hold"])
    p.add_argument("--feedforward", choices=["auto", "model", "command"], default="auto",
                   help="arm velocity feed-forward: the predictor's own slope while in contact and the "
                        "command's derivative in free space (auto, default); the slope always (model: no "
                        "velocity pulses at new samples, so no force chatter at the wall, but free motion "
                        "lags ~2 mm more); or the derivative always (command: rings in contact)")
    p.add_argument("--hold-timeout", type=runtime.positive_float, default=0.2, metavar="S",
                   help="safe-stop after this long without motion (default 0.2 s)")
    return p.parse_args(argv)


def publish(tel, t: float, core, state, f_true, f_sent) -> None:
    """The slave's telemetry of one tick (docs/telemetry.md)."""
    tel.put("force/true", t, f_true)
    tel.put("force/sent", t, f_sent)
    tel.put("arm/joints", t, state.q)
    tel.put("arm/command", t, state.target)
    tel.put("arm/points", t, core.world.points())
    for name, est in core.last_predictions.items():
        tel.put(f"motion/pred/{name}", t, est)


def run(argv=None) -> int:
    args = parse_args(argv)
    from dashboards import telemetry
    from master.scenario import load_scenario
    from netem.link.session import Kind, Link, enlarge_rcvbuf
    from predict.replay import with_param_files
    from netem.link.stream import RemoteStream
    from slave.core import DEFAULT_MODEL_PARAMS, SlaveConfig, SlaveCore

    sc, key, clock = runtime.start(args, "slave", load_scenario)
    core = SlaveCore(SlaveConfig.from_scenario(
        sc, noise=not args.no_noise, predictor=args.predictor, particles=args.particles, seed=args.seed,
        hold_timeout=args.hold_timeout, command_blend=args.command_blend, feedforward=args.feedforward,
        calibrate=runtime.calibration(args.calibrate),
        model_params=runtime.checked(with_param_files, DEFAULT_MODEL_PARAMS, args.params)))
    core.bank.warm_up()
    sock = socket.socket(socket.AF_INET6 if ":" in args.listen[0] else socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(args.listen)
    except OSError as exc:
        raise runtime.UsageError(f"cannot bind --listen {args.listen[0]}:{args.listen[1]}: {exc.strerror}") from None
    sock.setblocking(False)
    rcvbuf = enlarge_rcvbuf(sock)         # a burst is counted by the link, not dropped by the kernel
    link = Link(sock, peer=None, key=key, clock_ns=clock, clock_sync=args.clock_sync)
    log.info("listening on %s:%d (%s); scene %s, predictor %s, seed %d",
             *sock.getsockname()[:2], "authenticated" if key else "NO KEY: accepting the first peer only",
             sc.scene, args.predictor, args.seed)
    if args.realtime:
        log.info(try_realtime())
    tel = telemetry.from_args(args, "slave")
    tel.event("scene", scene_event(core.world))
    tel.event("config", {"process": "slave", "scenario": sc.name, "seed": args.seed,
                         "predictor": args.predictor, "particles": args.particles})
    stop = runtime.StopFlag()
    pacer = Pacer(1.0 / core.cfg.dt, clock=clock)

    def announce():                  # without a key, a new or restarted master accepts our session at
        if not key:                  # once (with a key the master's handshake keys both sides)
            for _ in range(3):
                link.hello()

    stream = RemoteStream(Kind.MOTION, "motion", log, peer="master", on_restart=core.reset_session,
                          on_new_peer=announce)
    sent = safe_stops_logged = 0
    hold_ns = int(args.hold_timeout * 1e9)

    def on_sample(t_s, now, msg):
        core.on_motion(t_s, now, msg.values, msg.truth)

    def on_tick(now_ns, now):
        nonlocal sent, safe_stops_logged
        f_sent, f_true, state = core.tick(now)
        if core.safe_stops != safe_stops_logged:      # an event tests and operators wait for
            safe_stops_logged = core.safe_stops
            log.info("safe stop #%d: %.0f ms without motion", safe_stops_logged,
                     core.safe_stop_latency[-1] * 1e3)
        if link.streaming(now_ns, hold_ns):     # only to a live peer: none after its BYE or a hold timeout of silence
            for t, f_late, f_late_true in core.missed_samples:     # a late tick's catch-up: the sensor sampled on
                sent += link.send(Kind.FORCE, f_late, sample_time_ns=round(t * 1e9), truth=f_late_true)
            sent += link.send(Kind.FORCE, f_sent, sample_time_ns=now_ns, truth=f_true)
            model = core.model_announcement(now)         # the model we predict with, for the master's replica
            if model is not None:
                link.send(Kind.MODEL, model, sample_time_ns=now_ns)
        if core.origin is None:        # no master yet: nothing to record (the recorder's t0 is
            return False               # its first sample, which should be the master's start)
        publish(tel, now, core, state, f_true, f_sent)
        return True

    end_ns = None if args.duration is None else pacer.start_ns + int(args.duration * 1e9)
    try:
        runtime.run_loop(clock=clock, pacer=pacer, stop=stop, link=link, stream=stream, tel=tel,
                         end_ns=end_ns, on_sample=on_sample, on_tick=on_tick,
                         diagnostics=lambda t: runtime.put_diagnostics(tel, t, link, core.bank, args.predictor))
    finally:
        if link.peer is not None:
            link.bye()
        summary = runtime.finish(core.summary(), pacer=pacer, stop=stop, stream=stream, link=link,
                                 bank=core.bank, sent=sent, sock=sock, rcvbuf=rcvbuf, tel=tel, args=args,
                                 scenario=sc.name)
        log.info("stopped (%s); %d force samples sent, %d motion received",
                 stop.signal or "duration reached", sent, summary["samples"]["received"])
    return 0


def main(argv=None) -> int:
    from dashboards.telemetry import TelemetryUnavailable
    return runtime.main_guard(run, argv, usage_errors=(TelemetryUnavailable,))


if __name__ == "__main__":
    sys.exit(main())
