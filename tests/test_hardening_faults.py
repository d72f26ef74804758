"""Issue 6, items 4, 5 and 6: link loss, restarts, flood — over real processes.

- Link loss: the proxy is paused (SIGSTOP) for 1 s and resumed (SIGCONT). The slave
  safe-stops (hold timeout 0.2 s) and the master fades the rendered force to zero
  within 100 ms of the last force sample; both resume when the link returns.
- Restarts: the slave is SIGKILLed and started again on its port mid-run (and, in a
  second system running at the same time, the master): the other side sees the new
  session, resets its predictors, resumes within 1 s of the new session's first datagram.
- Flood: a stranger sends valid-looking datagrams at 10 kHz (10x the 1 kHz force stream)
  to both processes: the legitimate streams still flow, every flood datagram is counted.
"""
from __future__ import annotations

import signal
import threading
import time

import pytest

from support import blast, jitter_probe, loop_p99_bound_us, master, slave, system, total, udp, valid
from netem.link.codec import Kind

PAUSE_S = 1.0


@pytest.fixture(scope="module")
def loss(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("loss")
    n, s, m, ports = system(tmp, master_duration=6.0)
    m.wait_for("paired with peer session", 30)
    time.sleep(1.5)
    n.signal(signal.SIGSTOP)
    time.sleep(PAUSE_S)
    n.signal(signal.SIGCONT)
    assert m.wait(40) == 0, m.text()[-3000:]
    s.wait_for(r"safe stop #2\b", 10)      # the end-of-run stop, hold timeout after the master's last motion
    assert s.stop(signal.SIGTERM) == 0 and n.stop(signal.SIGINT) == 0
    return {"slave": s.summary(), "master": m.summary()}


def test_link_loss_slave_safe_stops_in_bounded_time_and_resumes(loss):
    saf = loss["slave"]["safety"]
    lat = saf["safe_stop_latency_s"]
    assert saf["safe_stops"] >= 2 and saf["resumes"] >= 1, saf       # the pause (resumed), then the end
    assert saf["hold_timeout_s"] == 0.2
    assert 0.2 <= lat["values"][0] <= 0.2 + 0.05, lat                 # hold timeout + at most a few late ticks
    assert saf["stop_settle_s"]["n"] >= 1 and saf["stop_settle_s"]["values"][0] < 0.5, saf["stop_settle_s"]
    assert saf["outage_s"]["values"][0] < PAUSE_S + 0.3
    print("slave: safe stop after %.1f ms without motion, tip still after %.1f ms more, resumed after %.0f ms"
          % (lat["values"][0] * 1e3, saf["stop_settle_s"]["values"][0] * 1e3, saf["outage_s"]["values"][0] * 1e3))


def test_link_loss_master_fades_force_within_100ms_and_resumes(loss):
    saf = loss["master"]["safety"]
    fl = saf["fade_latency_s"]
    assert saf["force_fades"] >= 1 and fl["n"] >= 1
    assert fl["max"] <= 0.100 + 0.005, fl                               # 50 ms stale + 50 ms fade (+ a tick)
    assert saf["stale_rendered_max_n"] == 0.0                           # never a stale force
    assert saf["fade_recoveries"] >= 1                                  # force came back after the pause
    print("master: force zero %.1f ms after the last force sample (max over %d fades)" % (fl["max"] * 1e3, fl["n"]))


@pytest.fixture(scope="module")
def restarts(tmp_path_factory):
    res = {}
    # made here, not in the threads: tmp_path_factory.mktemp is not thread-safe
    tmp_slave, tmp_master = tmp_path_factory.mktemp("restart_slave"), tmp_path_factory.mktemp("restart_master")

    def slave_restart():
        tmp = tmp_slave
        n, s, m, ports = system(tmp, master_duration=120.0)
        m.wait_for("paired with peer session", 30)
        time.sleep(1.5)
        s.kill()
        s2 = slave(tmp, ports["slave"], name="slave2")
        s2.wait_for("paired with peer session", 60)    # start-up takes 2-7 s on the loaded machine
        time.sleep(3.0)          # 150 samples at 50 Hz; 1.5 s gave 37 with both systems on two busy cores
        assert m.stop(signal.SIGINT) == 0, m.text()[-3000:]
        assert s2.stop(signal.SIGINT) == 0 and n.stop(signal.SIGINT) == 0
        res["slave"] = {"master": m.summary(), "slave2": s2.summary(), "master_log": m.text()}

    def master_restart():
        tmp = tmp_master
        n, s, m, ports = system(tmp, master_duration=8.0)
        s.wait_for("paired with peer session", 30)
        time.sleep(1.5)
        m.kill()
        m2 = master(tmp, ports["proxy"], "--duration", "3", name="master2")
        assert m2.wait(40) == 0, m2.text()[-3000:]
        assert s.stop(signal.SIGINT) == 0 and n.stop(signal.SIGINT) == 0
        res["master"] = {"slave": s.summary(), "master2": m2.summary(), "slave_log": s.text()}

    threads = [threading.Thread(target=f) for f in (slave_restart, master_restart)]
    errors = []
    for t in threads:
        t.run = (lambda f: (lambda: _catch(f, errors)))(t._target)
        t.start()
    for t in threads:
        t.join(120)
    assert not errors, errors[0]
    return res


def _catch(f, errors):
    try:
        f()
    except BaseException as e:   # re-raised in the fixture
        errors.append(e)


def test_slave_restart_master_resyncs_within_1s(restarts):
    r = restarts["slave"]
    m = r["master"]
    rs = m["resync"]
    assert rs["restarts"] == 1 and m["link"]["peer_restarts"] == 1, rs
    assert rs["resync_s"]["max"] < 1.0, rs
    assert "slave session changed" in r["master_log"] and "predictors reset" in r["master_log"]
    assert r["slave2"]["samples"]["received"] > 50                 # the new slave was driven
    assert m["safety"]["fade_recoveries"] >= 1                      # force rendered again after the restart
    print("slave restart: master resynced %.1f ms after the new session's first datagram (outage %.2f s incl. "
          "process start)" % (rs["resync_s"]["max"] * 1e3, rs["events"][0]["gap_s"]))


def test_master_restart_slave_resyncs_within_1s(restarts):
    r = restarts["master"]
    s = r["slave"]
    rs = s["resync"]
    assert rs["restarts"] == 1 and s["link"]["peer_restarts"] == 1, rs
    assert rs["resync_s"]["max"] < 1.0, rs
    assert "master session changed" in r["slave_log"]
    assert r["master2"]["samples"]["received"] > 500               # the new master got force back
    assert s["safety"]["resumes"] >= 1
    print("master restart: slave resynced %.1f ms after the new session's first datagram (outage %.2f s incl. "
          "process start)" % (rs["resync_s"]["max"] * 1e3, rs["events"][0]["gap_s"]))


FLOOD_HZ = 10_000
FLOOD_S = 3.0


@pytest.fixture(scope="module", params=["unkeyed", "keyed"])
def flood(tmp_path_factory, request):
    """10 kHz of stranger datagrams into each running process. Without a key: valid-looking
    datagrams of another session (cheap 'stranger'). With a key, the worst case: the live
    peer's own session id with a wrong tag, so each one costs an HMAC ('tag'); the loops run
    under SCHED_FIFO (--realtime) when the system permits it."""
    keyed = request.param == "keyed"
    tmp = tmp_path_factory.mktemp(f"flood-{request.param}")
    k = int(FLOOD_HZ * FLOOD_S)
    args = []
    if keyed:
        kf = tmp / "link.key"
        kf.write_text(bytes(range(32)).hex() + "\n")
        kf.chmod(0o600)
        args = ["--key-file", str(kf), "--realtime"]
    with jitter_probe() as probe:
        n, s, m, ports = system(tmp, master_duration=FLOOD_S + 3.0, slave_args=args, master_args=args)
        slave_session = int(m.wait_for(r"paired with peer session ([0-9a-f]{16})", 30).group(1), 16)
        master_session = int(s.wait_for(r"paired with peer session ([0-9a-f]{16})", 30).group(1), 16)
        if keyed:
            wrong = bytes(range(100, 132))
            datagrams = {"slave": [valid(Kind.MOTION, 4, seq=10**6 + i, session=master_session, key=wrong)
                                   for i in range(100)] * (k // 100),
                         "master": [valid(Kind.FORCE, 3, seq=10**6 + i, session=slave_session, key=wrong)
                                    for i in range(100)] * (k // 100)}
        else:
            datagrams = {"slave": [valid(Kind.MOTION, 4, seq=1, session=77)] * k,
                         "master": [valid(Kind.FORCE, 3, seq=1, session=78)] * k}
        socks = []

        def go(side):
            sk = udp()
            socks.append(sk)
            blast(sk, ("127.0.0.1", ports[side]), datagrams[side], per_ms=FLOOD_HZ // 1000)

        ts = [threading.Thread(target=go, args=(side,)) for side in ("slave", "master")]
        for t in ts:
            t.start()
        for t in ts:
            t.join(60)
        assert m.wait(40) == 0, m.text()[-3000:]
        assert s.stop(signal.SIGINT) == 0 and n.stop(signal.SIGINT) == 0
        for sk in socks:
            sk.close()
    return {"probe": probe, "slave": s.summary(), "master": m.summary(), "k": k, "keyed": keyed,
            "fifo": "SCHED_FIFO priority" in s.text()}


def test_flood_legitimate_traffic_flows_drops_counted(flood):
    s, m = flood["slave"], flood["master"]
    cause = "tag" if flood["keyed"] else "stranger"
    for side in (s, m):
        rej = side["link"]["rejected"]
        assert rej[cause] == flood["k"] == total(rej), rej
        assert side["loop"]["period_error_us"]["p99"] < loop_p99_bound_us(flood["probe"]), \
            (side["loop"], flood["probe"])
        assert side["link"]["peer_restarts"] == 0
    assert s["samples"]["received"] == pytest.approx(m["samples"]["sent"], abs=3)
    assert m["samples"]["lost"] <= 0.01 * m["samples"]["received"]
    assert m["samples"]["received"] > 3000
    print("flood %s%s %d Hz x %.0f s to each: slave loop p99 %.0f us (overruns %d), master loop p99 %.0f us (overruns %d)"
          % ("keyed" if flood["keyed"] else "unkeyed", " SCHED_FIFO" if flood["fifo"] else "",
             FLOOD_HZ, FLOOD_S, s["loop"]["period_error_us"]["p99"], s["loop"]["overruns"],
             m["loop"]["period_error_us"]["p99"], m["loop"]["overruns"]))
