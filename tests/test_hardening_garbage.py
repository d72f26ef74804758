"""Issue 6, items 1 and 2 (no key): fuzzed datagrams into the running slave and master.

Proxy + slave + master run for real (lee2010 delay, no key); a stranger socket sends
fuzzed datagrams (random bytes, truncated, oversized, bit-flipped valid ones, wrong
magic/version/kind/flags, length mismatch, NaN/inf values) to the slave's port and to
the master's socket. Every datagram must be read and counted by the cause the codec
gives it (the test computes the expected cause of each one with the same decoder);
those that decode are valid-looking strangers and count as ``stranger``; the loops
keep running and timing; the slave says in its log that it paired with the first
peer only. The default suite fuzzes 20,000 datagrams per process; the slow test
100,000 per process (issue 6's figure).
"""
from __future__ import annotations

import signal
import time

import pytest

from support import blast, expected_causes, fuzz, jitter_probe, loop_p99_bound_us, system, total, udp

CODEC_CAUSES = ("short", "oversize", "magic", "version", "kind", "flags", "length", "untagged", "tag", "nonfinite")


def fuzz_run(tmp, n: int, master_duration: float, per_ms: int = 40):
    data_s, data_m = fuzz(n, seed=1), fuzz(n, seed=2)
    with jitter_probe() as probe:
        n_proc, s, m, ports = system(tmp, master_duration=master_duration)
        s.wait_for("paired with peer session", 20)
        m.wait_for("paired with peer session", 20)
        # a second of ticks first: the master's loop starts at pairing, and a p99 over the few hundred
        # ticks of a 20k blast would be its third-worst tick, the start-up's
        time.sleep(1.0)
        tx = udp()
        try:
            took_s = blast(tx, ("127.0.0.1", ports["slave"]), data_s, per_ms)
            took_m = blast(tx, ("127.0.0.1", ports["master"]), data_m, per_ms)
        finally:
            tx.close()
        time.sleep(0.3)
        assert m.stop(signal.SIGTERM) == 0, m.text()[-3000:]       # the master was told to run far longer
        assert s.stop(signal.SIGINT) == 0, s.text()[-3000:]
        assert n_proc.stop(signal.SIGTERM) == 0
    return {"probe": probe, "slave": s.summary(), "master": m.summary(),
            "slave_log": s.text(), "master_log": m.text(),
            "expected_slave": expected_causes(data_s), "expected_master": expected_causes(data_m),
            "n": n, "took": (took_s, took_m), "fuzz_port": tx}


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory):
    return fuzz_run(tmp_path_factory.mktemp("fuzz"), 20_000, master_duration=120.0)


def check(run, side):
    summ, exp = run[side], run[f"expected_{side}"]
    rej = summ["link"]["rejected"]
    lk = summ["link"]
    for c in CODEC_CAUSES:
        assert rej[c] == exp.get(c, 0), (side, c, rej, exp)
    assert rej["stranger"] == exp.get("ok", 0), (side, rej, exp)
    assert rej["internal"] == 0
    # every datagram read was accepted or counted once, and all fuzz was read
    assert lk["received"] == lk["accepted"] + total(rej)
    assert total(rej) >= run["n"]
    # the loop kept running and timing (shared, loaded 2-core machine: generous bound)
    loop = summ["loop"]
    assert loop["period_error_us"]["p99"] < loop_p99_bound_us(run["probe"]), (loop, run["probe"])
    # ... and kept receiving its peer's stream: what the peer sent arrived, but for what was in
    # flight at the end (about a round trip of the lee2010 delay: 0.3 s at most, at 50 Hz / 1 kHz)
    peer = run["master" if side == "slave" else "slave"]
    rate = {"slave": 50.0, "master": 1000.0}[side]
    assert summ["samples"]["received"] >= peer["samples"]["sent"] - 0.3 * rate, (summ["samples"], peer["samples"])
    return rej


def test_fuzz_into_slave_counted_by_cause(fuzzed):
    rej = check(fuzzed, "slave")
    s = fuzzed["slave"]
    assert s["stopped_by"] == "SIGINT"
    assert s["safety"]["rejected_values"] == 0          # nothing bad reached the core
    print("slave fuzz", fuzzed["n"], {k: v for k, v in rej.items() if v}, "loop", s["loop"])


def test_fuzz_into_master_counted_by_cause(fuzzed):
    rej = check(fuzzed, "master")
    m = fuzzed["master"]
    assert m["stopped_by"] == "SIGTERM"
    print("master fuzz", fuzzed["n"], {k: v for k, v in rej.items() if v}, "loop", m["loop"])


def test_without_key_slave_pairs_with_first_peer_only_and_logs_it(fuzzed):
    log = fuzzed["slave_log"]
    assert log.count("paired with peer session") == 1, log[-3000:]
    assert "no key" in log.lower()
    assert "rejecting datagrams from ('127.0.0.1'," in log
    s = fuzzed["slave"]
    # the master's motion all arrived (no loss configured) although strangers sent valid-looking motion
    assert s["samples"]["received"] == pytest.approx(fuzzed["master"]["samples"]["sent"], abs=3)
    assert s["link"]["peer_restarts"] == 0 and fuzzed["master"]["link"]["peer_restarts"] == 0


@pytest.mark.slow
def test_fuzz_100k_into_each_process(tmp_path):
    # 15 per ms: a loaded machine stalls a loop for ~100 ms now and then; faster, the kernel
    # drops datagrams past the 4 MiB receive buffer before the link can count them
    run = fuzz_run(tmp_path, 100_000, master_duration=120.0, per_ms=15)
    for side in ("slave", "master"):
        rej = check(run, side)
        print(side, "fuzz 100000", {k: v for k, v in rej.items() if v}, "loop", run[side]["loop"],
              "sent in %.1f s" % run["took"][side == "master"])
