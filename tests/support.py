"""Shared helpers of the hardening tests (tests/test_hardening_*.py): start the real
processes on free ports of 127.0.0.1, wait for their log lines, stop them by signal
and read their summaries; build fuzzed and hand-made datagrams. No tests here."""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import socket
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from dashboards.runs import processes
from dashboards.viz.snapshot import rerun_binary
from netem.addresses import free_port  # the tests' one free_port
from netem.link.codec import (HANDSHAKE_KINDS, HEADER, VERSION, DecodeError, Kind, Message, Tagger, encode,
                              open_body, parse_header)
from netem.link.keys import handshake_key

ENV = {k: v for k, v in os.environ.items() if not k.startswith("TELEPREDICT_")}
ENV.update(CI="1", RUST_LOG="error", PYTHONUNBUFFERED="1")
PY = sys.executable


class Proc(processes.Proc):
    """One process of the system (``python -m ARGV...``), its stderr+stdout in a log file, and its
    --summary-json beside it."""

    def __init__(self, name: str, argv: list[str], tmp: Path, summary: bool = True, env=None, prefix=()):
        self.tmp = Path(tmp)
        self.summary_path = self.tmp / f"{name}.json" if summary else None
        full = [*prefix, PY, "-m", *argv] + (["--summary-json", str(self.summary_path)] if summary else [])
        super().__init__(name, full, self.tmp, env or ENV)

    def summary(self) -> dict:
        assert self.summary_path is not None and self.summary_path.exists(), \
            f"{self.name} wrote no summary:\n{self.text()[-3000:]}"
        return json.loads(self.summary_path.read_text())


def _tel(extra) -> list:
    """--no-telemetry unless the caller gives Zenoh endpoints."""
    return [] if any(str(a).startswith("--zenoh") for a in extra) else ["--no-telemetry"]


def slave(tmp, port: int, *extra, name="slave", **kw) -> Proc:
    return Proc(name, ["slave", "--listen", f"127.0.0.1:{port}", *_tel(extra), *extra], tmp, **kw)


def master(tmp, port: int, *extra, name="master", **kw) -> Proc:
    return Proc(name, ["master", "--connect", f"127.0.0.1:{port}", *_tel(extra), *extra], tmp, **kw)


def proxy(tmp, listen: int, upstream: int, *extra, name="netem", **kw) -> Proc:
    return Proc(name, ["netem", "--listen", f"127.0.0.1:{listen}", "--upstream", f"127.0.0.1:{upstream}",
                       "--preset", "lee2010", *extra], tmp, **kw)


def system(tmp, *, slave_args=(), master_args=(), proxy_args=(), master_duration=6.0):
    """Proxy + slave + master on free ports; returns (proxy, slave, master, ports) once the master runs."""
    sp, pp = free_port(), free_port()
    s = slave(tmp, sp, *slave_args)
    n = proxy(tmp, pp, sp, *proxy_args)
    s.wait_for("listening on")
    m = master(tmp, pp, "--duration", str(master_duration), *master_args)
    m.wait_for("sending to")
    return n, s, m, {"slave": sp, "proxy": pp, "master": master_port(m)}


def master_port(m: Proc) -> int:
    return int(m.wait_for(r"sending to \S+ from [\d.]+:(\d+)").group(1))


def total(d: dict) -> int:
    return sum(d.values())


class Tap(threading.Thread):
    """A transparent UDP relay between the master and the slave that keeps a copy of every datagram."""

    def __init__(self, slave_addr):
        super().__init__(daemon=True)
        self.sock = udp()
        self.sock.settimeout(0.05)
        self.slave_addr = slave_addr
        self.master_addr = None
        self.up: list[bytes] = []
        self.down: list[bytes] = []
        self.down_at: list[float] = []           # time.monotonic() of each slave -> master datagram
        self.halt = threading.Event()

    def run(self):
        while not self.halt.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except (socket.timeout, OSError):
                continue
            if addr == self.slave_addr:
                if self.master_addr is not None:
                    self.down.append(data)
                    self.down_at.append(time.monotonic())
                    try:
                        self.sock.sendto(data, self.master_addr)
                    except OSError:
                        pass
            else:
                self.master_addr = addr
                self.up.append(data)
                self.sock.sendto(data, self.slave_addr)


# ---------------------------------------------------------------- datagrams
def valid(kind=Kind.MOTION, n=4, session=None, seq=1, key=None, rng=None, truth=True, values=None) -> bytes:
    rng = rng or np.random.default_rng(0)
    v = rng.normal(0, 0.01, n) + (0.3 if kind == Kind.MOTION else 0) if values is None else np.asarray(values, float)
    return encode(Message(kind, session or int(rng.integers(1, 1 << 62)), seq, time.monotonic_ns(),
                          time.monotonic_ns(), v, v.copy() if truth else None, None, 0), key)


def hand_built(values, kind=Kind.MOTION, session=12345, seq=1, t_ns=None) -> bytes:
    """A datagram built byte by byte (the codec's encode refuses NaN/inf)."""
    t_ns = time.monotonic_ns() if t_ns is None else t_ns
    v = np.asarray(values, dtype="<f8")
    return HEADER.pack(b"TPLK", VERSION, int(kind), 0, len(v), session, seq, t_ns, t_ns, 0, 0) + v.tobytes()


def fuzz(n: int, seed: int = 0, key=None) -> list[bytes]:
    """Random bytes, truncated, oversized, bit-flipped valid ones, wrong version/magic/kind/flags,
    length mismatch, NaN/inf values: a mix of every way a datagram can be bad."""
    rng = np.random.default_rng(seed)
    base = [valid(Kind.MOTION, 4, rng=rng, key=key), valid(Kind.FORCE, 3, rng=rng, key=key),
            valid(Kind.HEARTBEAT, 0, rng=rng, truth=False, key=key)]
    out = []
    for i in range(n):
        b = bytearray(base[i % 3])
        c = i % 10
        if c == 0:
            b = bytearray(rng.bytes(int(rng.integers(0, 1400))))
        elif c == 1:
            b = b[: int(rng.integers(0, len(b)))]
        elif c == 2:
            b = b + rng.bytes(int(rng.integers(1100, 1500)))
        elif c == 3:
            for _ in range(int(rng.integers(1, 4))):
                j = int(rng.integers(0, len(b)))
                b[j] ^= 1 << int(rng.integers(0, 8))
        elif c == 4:
            b[4] = int(rng.integers(2, 256))
        elif c == 5:
            b = b + rng.bytes(int(rng.integers(1, 16))) if rng.random() < 0.5 else b[:-8]
        elif c == 6:
            b[0:4] = rng.bytes(4)
        elif c == 7:
            b[5] = int(rng.integers(6, 256))
        elif c == 8:
            b[6] |= 0x08 << int(rng.integers(0, 5))
        else:
            b = bytearray(hand_built([np.nan, np.inf, -np.inf, 0.3][: 1 + i % 4] + [0.0] * (3 - i % 4)))
        out.append(bytes(b))
    return out


def expected_causes(datagrams, key=None) -> dict:
    """What a receiver with no paired session must say about each datagram, in its order of checks
    ('ok' = decodes; the link then judges): the header's cheap checks; with a key, HELLO/CHALLENGE
    against the handshake key, and any other kind is 'session' (no session keys) before any HMAC."""
    hs = Tagger(handshake_key(key)) if key is not None else None
    counts: dict[str, int] = {}
    for d in datagrams:
        try:
            head = parse_header(d)
            if key is not None and head.kind not in HANDSHAKE_KINDS:
                raise DecodeError("session", "no session keys")
            open_body(d, head, hs)
            c = "ok"
        except DecodeError as e:
            c = e.cause
        counts[c] = counts.get(c, 0) + 1
    return counts


def blast(sock: socket.socket, addr, datagrams, per_ms: int = 40) -> float:
    """Send paced (``per_ms`` datagrams per millisecond at most) so the receiver's buffer never
    overflows and every datagram is read and counted. Returns the seconds it took."""
    t0 = time.monotonic()
    burst = 10 * per_ms
    for i in range(0, len(datagrams), burst):
        for d in datagrams[i:i + burst]:
            sock.sendto(d, addr)
        delay = t0 + (i + burst) / per_ms * 1e-3 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    return time.monotonic() - t0


def udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s

#: The loops' 1 ms p99 target is a benchmark figure (measured and quoted in the notes);
#: under fuzz, flood or a dead telemetry peer the tests check the loops keep running
#: on time to within the bound docs/safety.md states (p99 < 5 ms on a shared 2-core machine),
#: or within PROBE_FACTOR x what the machine gives a loop that does nothing (jitter_probe), where
#: that is worse: a VM whose host takes 15-30 % of its CPU stalls every process for milliseconds
LOOP_P99_BOUND_US = 5_000
PROBE_FACTOR = 1.5

_PROBE = """
import signal, sys
from netem.link.pacing import Pacer
stop = []
signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
pacer = Pacer(1000.0, spin_ns=0)
for _ in range(int(float(sys.argv[1]) * 1000)):
    if stop:
        break
    pacer.wait()
print(pacer.stats.summary()["period_error_us"]["p99"])
"""


@contextlib.contextmanager
def jitter_probe(max_s: float = 180.0):
    """A 1 kHz loop on the loops' own Pacer that does no work and only sleeps (no spin: it adds no
    load), run for as long as the block: yields a dict whose "p99_us" is, when the block ends, its
    period error's p99 -- what this machine's scheduler and hypervisor give a loop under the same
    load, with none of our code in it."""
    p = subprocess.Popen([PY, "-c", _PROBE, str(max_s)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=ENV)
    out: dict = {}
    try:
        yield out
    finally:
        p.send_signal(signal.SIGTERM)
        stdout, stderr = p.communicate(timeout=20)
        assert p.returncode == 0, stderr
        out["p99_us"] = float(stdout.strip())


def loop_p99_bound_us(probe: dict) -> float:
    """The bound a loop's p99 period error is held to under a fault (LOOP_P99_BOUND_US, PROBE_FACTOR)."""
    return max(LOOP_P99_BOUND_US, PROBE_FACTOR * probe["p99_us"])


# ---------------------------------------------------------------- two hosts
def ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


@contextlib.contextmanager
def two_namespaces(prefix: str, subnet: str):
    """Network namespaces A and B joined by a veth pair, addresses ``subnet``.1 and .2 (a /24),
    deleted afterwards (with the pair). pytest.skip with the reason where they cannot be made."""
    if shutil.which("ip") is None:
        pytest.skip("iproute2 'ip' not found")
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (CAP_NET_ADMIN)")
    tag = os.getpid() % 100000
    a, b = f"{prefix}A{tag}", f"{prefix}B{tag}"
    addrs = {a: f"{subnet}.1", b: f"{subnet}.2"}
    try:
        r = ip("netns", "add", a, check=False)
        if r.returncode != 0:
            pytest.skip(f"cannot create network namespaces here: {r.stderr.strip()}")
        ip("netns", "add", b)
        va, vb = f"{prefix.lower()}a{tag}", f"{prefix.lower()}b{tag}"
        ip("link", "add", va, "type", "veth", "peer", "name", vb)
        for ns, dev in ((a, va), (b, vb)):
            ip("link", "set", dev, "netns", ns)
            ip("-n", ns, "addr", "add", f"{addrs[ns]}/24", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")
        yield {"a": a, "b": b, "addr_a": addrs[a], "addr_b": addrs[b]}
    except subprocess.CalledProcessError as e:
        pytest.skip(f"cannot set up the veth pair: {e.stderr.strip()}")
    finally:
        for ns in (a, b):
            ip("netns", "del", ns, check=False)


# ---------------------------------------------------------------- recordings
def free_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"


def rows_per_entity(path: Path) -> tuple[dict[str, int], set[str]]:
    from rerun.chunk import RrdReader
    r = RrdReader(path)
    counts: Counter = Counter()
    static = set()
    for c in r.stream():
        if c.is_static:
            static.add(c.entity_path)
        else:
            counts[c.entity_path] += c.num_rows
    return dict(counts), static


def verify(path: Path) -> None:
    exe = rerun_binary()
    if exe is None:
        pytest.skip("the rerun CLI is not installed")
    p = subprocess.run([exe, "rrd", "verify", str(path)], env=ENV, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr + p.stdout
