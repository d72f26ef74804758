"""Issue 6, items 3 and 8: bad values, and telemetry with no Zenoh peer reachable.

The test itself plays the master for a real slave process and the slave for a real
master process (a Link on a test socket), and sends bad values: NaN/inf (hand-built
datagrams: the codec's encode refuses them), the wrong number of values, absurd
magnitudes, positions outside the arm's workspace, forces beyond the device limit.
Both processes publish telemetry to a Zenoh endpoint where nobody listens.
"""
from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest

from netem.link.session import Kind, Link
from support import free_port, hand_built, jitter_probe, loop_p99_bound_us, master, slave, udp

N_NAN, N_SHAPE, N_ABSURD = 50, 20, 20


def pace(period, n, fn):
    t0 = time.monotonic()
    for i in range(n):
        fn(i)
        d = t0 + (i + 1) * period - time.monotonic()
        if d > 0:
            time.sleep(d)


def fake_master(port, out):
    sock = udp()
    link = Link(sock, peer=("127.0.0.1", port))
    addr = ("127.0.0.1", port)
    home = np.array([0.30, 0.0, 0.05, 0.0])
    # receive too: the echo of the slave's force gives the slave its clock-offset estimate
    send = lambda v: (link.receive(), link.send(Kind.MOTION, np.asarray(v, float), time.monotonic_ns(),
                                                truth=np.asarray(v, float)))
    link.hello()
    pace(0.02, 25, lambda i: send(home))                                  # 0.5 s of good motion
    link.receive()
    for i in range(N_NAN):
        sock.sendto(hand_built([np.nan, np.inf, -np.inf, np.nan][: 1 + i % 4] + [0.3] * (3 - i % 4),
                               session=link.session, seq=10_000 + i), addr)
    for _ in range(N_SHAPE):
        link.receive()
        link.send(Kind.MOTION, np.array([0.3, 0.0, 0.05]), time.monotonic_ns())
    for _ in range(N_ABSURD):
        link.send(Kind.MOTION, np.array([50.0, -1e9, 0.05, 0.0]), time.monotonic_ns())
    pace(0.02, 60, lambda i: send([0.60, 0.0, 0.05, 0.0]))               # 1.2 s outside the reach (0.45 m)
    out["slave_sent"] = link.sent
    sock.close()


def fake_slave(sock, out):
    link = Link(sock)
    end = time.monotonic() + 20
    while link.peer is None and time.monotonic() < end:          # wait for the master's first datagram
        link.receive()
        time.sleep(0.001)
    addr = link.peer
    send = lambda f: (link.receive(), link.send(Kind.FORCE, np.asarray(f, float), time.monotonic_ns(),
                                                truth=np.asarray(f, float)))
    pace(0.001, 500, lambda i: send([1.0, 0.0, 0.0]))
    for i in range(N_NAN):
        sock.sendto(hand_built([np.nan, 0.0, np.inf][: 1 + i % 3] + [0.0] * (2 - i % 3), kind=Kind.FORCE,
                               session=link.session, seq=100_000 + i), addr)
    for _ in range(N_SHAPE):
        link.send(Kind.FORCE, np.array([1.0, 0.0, 0.0, 0.0]), time.monotonic_ns())
    for _ in range(N_ABSURD):
        link.send(Kind.FORCE, np.array([1e5, 0.0, 0.0]), time.monotonic_ns())
    pace(0.001, 1000, lambda i: send([50.0, 0.0, 0.0]))        # 1 s far beyond the device's 7.9 N peak
    out["master_sent"] = link.sent


@pytest.fixture(scope="module")
def bad(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("values")
    dead_zenoh = f"tcp/127.0.0.1:{free_port(__import__('socket').SOCK_STREAM)}"   # nobody listens there
    sp = free_port()
    out = {}
    with jitter_probe() as probe:
        s = slave(tmp, sp, "--zenoh-connect", dead_zenoh)
        fs = udp()
        m = master(tmp, fs.getsockname()[1], "--duration", "6", "--zenoh-connect", dead_zenoh)
        s.wait_for("listening on")
        t1 = threading.Thread(target=fake_master, args=(sp, out))
        t2 = threading.Thread(target=fake_slave, args=(fs, out))
        t1.start(); t2.start(); t1.join(60); t2.join(60)
        assert m.wait(40) == 0, m.text()[-3000:]
        assert s.stop(signal.SIGINT) == 0, s.text()[-3000:]
        fs.close()
    return {"probe": probe, "slave": s.summary(), "master": m.summary(), **out}


def test_slave_rejects_nan_shape_absurd_and_clamps_out_of_workspace(bad):
    s = bad["slave"]
    rej, saf = s["link"]["rejected"], s["safety"]
    assert rej["nonfinite"] == N_NAN                       # decoded, found NaN/inf: dropped before the core
    assert saf["rejected_values"] == N_SHAPE
    assert saf["rejected_out_of_range"] == N_ABSURD
    assert saf["targets_clamped"] > 500                    # ~1.2 s of targets beyond the reach
    assert saf["nonfinite_predictions"] == 0
    tip = np.array(s["arm"]["tip_end"])
    assert np.hypot(tip[0], tip[1]) <= 0.45 + 1e-3, tip   # the arm stayed in its workspace
    print("slave bad values:", {"nonfinite": rej["nonfinite"], **{k: saf[k] for k in (
        "rejected_values", "rejected_out_of_range", "targets_clamped")}}, "tip", tip.round(4).tolist())


def test_master_rejects_bad_forces_and_device_clamps(bad):
    m = bad["master"]
    rej, saf, dev = m["link"]["rejected"], m["safety"], m["device"]
    assert rej["nonfinite"] == N_NAN
    assert saf["rejected_values"] == N_SHAPE
    assert saf["rejected_out_of_range"] == N_ABSURD
    assert dev["peak_limited"] + dev["thermal_limited"] > 100      # the limiter engaged (tick count varies with load)
    assert dev["max_rendered_n"] <= dev["peak_force_n"] + 1e-9
    assert dev["nonfinite_force"] == 0
    print("master bad values:", {"nonfinite": rej["nonfinite"], "rejected_values": saf["rejected_values"],
                                 "rejected_out_of_range": saf["rejected_out_of_range"]}, "device", dev)


def test_telemetry_down_loops_keep_timing_and_count(bad):
    for side in ("slave", "master"):
        d = bad[side]
        tel = d["telemetry"]
        assert tel["published"] + tel["unmatched"] + tel["dropped"] > 1000, tel
        assert d["loop"]["period_error_us"]["p99"] < loop_p99_bound_us(bad["probe"]), (d["loop"], bad["probe"])
        print(side, "telemetry to nobody:", tel, "loop p99 %.0f us" % d["loop"]["period_error_us"]["p99"])
