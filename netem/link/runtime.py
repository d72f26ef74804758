"""The process runtime that the master and slave shells share.

Common command-line options, the clock (with an optional artificial offset,
to test unsynchronised hosts), SIGINT/SIGTERM handling, the summary file and
one-line usage errors. Everything here is plumbing; the behaviour is in the cores.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
import tempfile
import time

log = logging.getLogger("telepredict")


class UsageError(Exception):
    """A bad argument or file: reported in one line, exit status 2."""


def address(text: str) -> tuple[str, int]:
    """argparse type for HOST:PORT (netem's parser: one syntax for every tool)."""
    from netem.addresses import parse_addr
    try:
        return parse_addr(text, "HOST:PORT")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def listen_address(text: str) -> tuple[str, int]:
    """argparse type for a HOST:PORT to bind; port 0 = an ephemeral port (logged)."""
    from netem.addresses import parse_addr
    try:
        return parse_addr(text, "HOST:PORT", allow_zero=True)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def particles_arg(text: str):
    if text == "kld":
        return "kld"
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"particles must be a positive integer or 'kld', got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"particles must be ≥ 1, got {n}")
    return n


def _number(text: str, lowest=None, strict: bool = False, convert=float, kind: str = "finite number"):
    """``text`` as a number of ``convert``'s type, finite, and >= (or, ``strict``, >) ``lowest``."""
    try:
        v = convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a{'n integer' if convert is int else ' number'}, "
                                         f"got {text!r}") from None
    if not math.isfinite(v) or (lowest is not None and (v <= lowest if strict else v < lowest)):
        bound = "" if lowest is None else f" {'>' if strict else '≥'} {lowest:g}"
        raise argparse.ArgumentTypeError(f"expected {'an' if kind[0] in 'aeiou' else 'a'} {kind}{bound}, got {text!r}")
    return v


def finite_float(text: str) -> float:
    """argparse type: any finite number (NaN and inf are refused)."""
    return _number(text)


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0 (e.g. a seed)."""
    return _number(text, 0, convert=int, kind="integer")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (a count)."""
    return _number(text, 1, convert=int, kind="integer")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    return _number(text, 0, strict=True)


def nonnegative_float(text: str) -> float:
    """argparse type: a finite number ≥ 0."""
    return _number(text, 0)


def add_common_args(p: argparse.ArgumentParser, default_predictor: str, predictors: list[str]) -> None:
    """The options master and slave share."""
    p.add_argument("--scenario", default="lee2010",
                   help="scenario name (packaged: lee2010, free) or path to a TOML file (default lee2010)")
    p.add_argument("--predictor", default=default_predictor, choices=predictors,
                   help=f"predictor in charge; the others run in shadow (default {default_predictor})")
    p.add_argument("--particles", type=particles_arg, default=200,
                   help="particles per particle filter, or 'kld' for KLD-adaptive (default 200)")
    p.add_argument("--seed", type=int, default=0, help="run seed (default 0); logged in the summary")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="stop after this many seconds (default: master: the scenario's; slave: until signalled)")
    p.add_argument("--summary-json", metavar="FILE", help="write the run summary here at exit")
    p.add_argument("--key-file", metavar="FILE",
                   help="shared 32-byte key (64 hex chars, `python -m netem keygen`): authenticate every datagram")
    p.add_argument("--run", default=os.environ.get("TELEPREDICT_RUN", "live"),
                   help="run id used in telemetry keys (default $TELEPREDICT_RUN or 'live')")
    p.add_argument("--no-telemetry", action="store_true", help="do not publish telemetry to Zenoh")
    p.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable), e.g. tcp/10.0.0.2:7447 for a zenohd router")
    p.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT", help="Zenoh endpoint to listen on")
    p.add_argument("--clock-sync", choices=["echo", "local"], default="echo",
                   help="how sample times reach our clock: estimate the peer's clock offset from the "
                        "link's echoes (echo, default; assumes symmetric paths) or trust that the clocks "
                        "already agree (local: one host or PTP; no offset error)")
    p.add_argument("--clock-offset", type=finite_float, default=0.0, metavar="S",
                   help="add S seconds to this process's clock (to test unsynchronised hosts)")
    p.add_argument("--no-noise", action="store_true", help="turn the scenario's sensor noise off")
    p.add_argument("--command-blend", type=nonnegative_float, default=0.02, metavar="S",
                   help="the slave spreads each new sample's jump of its prediction over S seconds before it "
                        "reaches the arm; the master rebuilds that command, so give both the same "
                        "(default 0.02 = one motion period; 0 = off)")
    p.add_argument("--params", action="append", metavar="FILE.toml", default=None,
                   help="model parameters from `python -m predict fit` (repeatable; each file names its model) "
                        "instead of the calibrated defaults")
    p.add_argument("--calibrate", choices=("on", "off"), default="on",
                   help="the predictors learn their models' parameters from the stream as it arrives, starting "
                        "from the defaults, fitted in a low-priority child process (default on; a slave "
                        "announces its motion model to the master's command replica; "
                        "docs/predict.md#self-calibration)")
    p.add_argument("--realtime", action="store_true", help="ask for SCHED_FIFO (says so when not permitted)")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])


def add_calibrate_sides(p: argparse.ArgumentParser) -> None:
    """--calibrate for what drives both sides (demo, offline): the live processes' defaults unless told."""
    p.add_argument("--calibrate", choices=("on", "master", "off"), default="on",
                   help="whose predictors learn their parameters from the stream: both sides' (default, as "
                        "the live processes' defaults; the slave announces its motion model to the master's "
                        "command replica), the master's only, or none (off); docs/predict.md#self-calibration")


def calibrating_sides(choice: str) -> tuple[bool, bool]:
    """(master calibrates, slave calibrates) for add_calibrate_sides' choice."""
    return choice != "off", choice == "on"


def calibration(choice: str) -> bool | str:
    """An on/off calibration option as the cores take it: live, the fits run in the background (a loop
    never waits), and the interpreter hands the GIL back to the loop thread after 0.2 ms, not 5 ms."""
    if choice != "on":
        return False
    sys.setswitchinterval(2e-4)
    return "background"


def start(args, process: str, load_scenario):
    """What both shells do first with their common options: logging, then the scenario (a bad one
    is a UsageError), the key and the clock. Returns (scenario, key or None, clock_ns)."""
    setup_logging(args.log_level, process)
    return checked(load_scenario, args.scenario), load_key(args.key_file), make_clock(args.clock_offset)



def make_clock(offset_s: float):
    """Monotonic nanoseconds shifted by ``offset_s`` (0 in normal use)."""
    off = int(round(offset_s * 1e9))
    if off == 0:
        return time.monotonic_ns
    return lambda: time.monotonic_ns() + off


class StopFlag:
    """Set by SIGINT/SIGTERM; the loop checks it each tick and exits cleanly."""

    def __init__(self):
        self.stop = False
        self.signal: str | None = None
        signal.signal(signal.SIGINT, self._handler)
        signal.signal(signal.SIGTERM, self._handler)

    def _handler(self, signum, frame):
        self.stop = True
        self.signal = signal.Signals(signum).name


def checked(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` with a ValueError or OSError (a bad name, file or value the user
    gave) turned into a UsageError: one line, exit 2."""
    try:
        return fn(*args, **kwargs)
    except (ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None


def load_key(path: str | None) -> bytes | None:
    if path is None:
        return None
    from netem.link.keys import load_key as _load
    try:
        return _load(path)
    except (OSError, ValueError) as exc:
        raise UsageError(f"--key-file {path}: {exc}") from None


def write_json(path: str | None, data: dict) -> None:
    """Write atomically (temp file + rename) so a reader never sees half a summary."""
    if not path:
        return
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".summary-", suffix=".json")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1, default=_json_default)
        f.write("\n")
    os.replace(tmp, path)


def _json_default(o):
    import numpy as np
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if hasattr(o, "spec"):             # a noise law (a fitted one is in a calibrating filter's diagnostics)
        return o.spec
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def main_guard(fn, argv=None, usage_errors: tuple[type[BaseException], ...] = ()) -> int:
    """Run ``fn(argv)``; a UsageError (or one of ``usage_errors``: problems the user fixes, such
    as a missing package) is one line on stderr, exit 2."""
    try:
        return fn(argv)
    except (UsageError, *usage_errors) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def setup_logging(level: str, process: str) -> None:
    logging.basicConfig(level=getattr(logging, level), stream=sys.stderr,
                        format=f"%(asctime)s {process} %(levelname)s %(message)s")


def connect(link, timeout_s: float, resend_s: float = 0.25) -> bool:
    """Open the session before the operator starts: HELLO every ``resend_s`` until the peer
    answers (a CHALLENGE with a key, its first datagram without), at most ``timeout_s``.
    What arrives meanwhile is read and counted, not used. False on timeout: the link keeps
    trying from the loop (a keyed initiator re-sends HELLO while unpaired)."""
    import select
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        link.hello()
        until = min(deadline, time.monotonic() + resend_s)
        while (left := until - time.monotonic()) > 0:
            select.select([link.sock], [], [], left)
            link.receive()
            if link.paired:
                return True
    return link.paired


def run_loop(*, clock, pacer, stop, link, stream, tel, end_ns: int | None, on_sample, on_tick,
             diagnostics) -> None:
    """The 1 kHz loop both shells run, until a signal or ``end_ns``.

    Each tick: wait for the pacer, drain the link's stream into
    ``on_sample(t_s, now, msg)``, step the side with ``on_tick(now_ns, now)``,
    which sends and publishes and returns whether the tick is recorded (the slave
    records nothing before its first master); a recorded tick publishes the loop's
    timing, and every 20th the slow ``diagnostics(now)``. The pacer's stats get each
    recorded tick's work time too.
    """
    while not stop.stop and (end_ns is None or clock() < end_ns):
        tick_ns = pacer.wait()
        now_ns = clock()
        now = now_ns / 1e9
        for t_s, msg in stream.poll(link, now, tel):
            on_sample(t_s, now, msg)
        if on_tick(now_ns, now):
            tel.put("loop/period_error_us", now, (now_ns - tick_ns) / 1e3)
            if pacer.k % 20 == 0:
                diagnostics(now)
            pacer.stats.add_work((clock() - now_ns) / 1e3)


def run_loop_summary(pacer, stop) -> dict:
    return {"loop": pacer.stats.summary(), "stopped_by": stop.signal or "duration"}


def put_diagnostics(tel, t: float, link, bank, predictor: str) -> None:
    """The slow-changing link and PF figures (the shells call it every 20 ticks)."""
    tel.put("link/rtt_ms", t, link.rtt_ns / 1e6)
    tel.put("link/offset_ms", t, link.offset_ns / 1e6)
    if predictor.startswith("pf"):
        d = bank.diagnostics(predictor)
        tel.put("pf/ess", t, d.get("ess", float("nan")))
        tel.put("pf/n", t, d.get("n_particles", float("nan")))


def finish(summary: dict, *, pacer, stop, stream, link, bank, sent: int, sock, rcvbuf,
           tel, args, scenario: str) -> dict:
    """Complete a process summary, publish it, close telemetry and socket, write --summary-json.

    Telemetry is flushed before the summary event is built, so the event's row counts are
    final (what a recorder got of this process must equal its ``published``) and its event
    counts are those before the summary event itself; --summary-json gets the counts taken
    after close(), which include it (docs/telemetry.md, "Counts that reconcile")."""
    summary.update(run_loop_summary(pacer, stop))
    summary.update(stream.summary(link, bank, sent))
    summary["socket"] = {"rcvbuf": rcvbuf, "local": list(sock.getsockname()[:2])}
    summary["seed"] = args.seed
    summary["scenario"] = scenario
    tel.flush()
    summary["telemetry"] = tel.stats()
    tel.event("summary", summary)
    tel.close()
    summary["telemetry"] = tel.stats()
    sock.close()
    write_json(args.summary_json, summary)
    return summary
