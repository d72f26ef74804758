"""The whole system: master, netem proxy, slave (and recorder) as real processes
over loopback UDP, the offline driver, and their agreement.

The live runs go through ``python -m dashboards demo`` (what the README's main
command runs), on free ephemeral ports on 127.0.0.1, bounded in time.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dashboards.runs.offline import OfflineConfig, run as run_offline

ENV = dict(os.environ, CI="1", RUST_LOG="error")
DEMO_TIMEOUT = 150


def run_demo(tmp: Path, *extra: str) -> dict:
    p = subprocess.run([sys.executable, "-m", "dashboards", "demo", "--out", str(tmp), *extra],
                       capture_output=True, text=True, timeout=DEMO_TIMEOUT, env=ENV)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    (run_dir,) = [d for d in tmp.iterdir() if d.is_dir()]
    assert (run_dir / "summary.md").read_text().startswith("# telepredict run")
    return {"dir": run_dir, "metrics": json.loads((run_dir / "metrics.json").read_text()), "stdout": p.stdout}


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """One 5 s lee2010 run without the recorder (its numbers are asserted below)."""
    return run_demo(tmp_path_factory.mktemp("live"), "--no-record")


def rmse(side: dict, name: str, mode: str = "full") -> float:
    return side["predictors"][name][mode]["rmse"]


@pytest.mark.slow
def test_live_run_delivers_the_streams_through_the_proxy(live):
    m = live["metrics"]
    master, slave, netem = m["master"], m["slave"], m["netem"]
    # no loss configured: every datagram the proxy saw was forwarded, no sequence gaps
    assert netem["up"]["lost"] == 0 and netem["down"]["lost"] == 0
    # force: every datagram sent arrived (no sequence gaps above), and the stream ran at ~1 kHz for
    # the master's 5 s (less the start-up round trip; a late slave tick sends the periods it missed too)
    expected = 1000 * master["duration_s"] - 2 * slave["delay_ms"]["mean"]
    assert master["samples"]["received"] >= 0.9 * expected
    assert master["samples"]["lost"] <= 0.01 * master["samples"]["received"]
    assert slave["samples"]["received"] >= 0.99 * master["samples"]["sent"]
    assert master["samples"]["sent"] == pytest.approx(250, abs=3)                       # 50 Hz × 5 s
    # the delay seen end to end is the lee2010 preset's (mean ≈ 63 ms, max ≈ 132 ms) plus loop time
    for side in (master, slave):
        d = side["delay_ms"]
        assert 40 < d["mean"] < 100 and d["max"] < 400, d     # max: preset ≈ 132-175 ms + loop stalls under load
    # the tip meets the wall
    assert slave["contact"]["max_force_n"] > 0.5
    assert slave["contact"]["ticks"] > 200


@pytest.mark.slow
def test_live_predictors_beat_hold_last(live):
    master, slave = live["metrics"]["master"], live["metrics"]["slave"]
    assert rmse(slave, "pf") < rmse(slave, "hold")
    # live runs of one seed spread far more than offline ones (seed 0: 0.59-0.82 x hold-last over 12 demos
    # on one machine; 0.54-0.97 over 7 on a 2-core AMD EPYC, where the contact PF's near-static wall and
    # stiffness particles differ from run to run: docs/predict.md), so live it must only not lose to
    # hold-last; the tight, deterministic bound is on the offline runs
    assert rmse(master, "pf_contact") < rmse(master, "hold")


@pytest.fixture(scope="module")
def offline():
    """Offline lee2010 runs of seeds 0-3 (the evaluation seeds), the predictors the tests below score."""
    return [run_offline(OfflineConfig(seed=s, slave={"predictors": ("hold", "kf")},
                                      master={"predictors": ("hold",)}))
            for s in range(4)]


def test_offline_contact_pf_is_well_below_hold_last(offline):
    """Deterministic: seeds 0-9 give 0.58 +- 0.03 x hold-last (docs/master.md); 0.80 at the start of
    2026-12-12, when the input was the master's own position."""
    ratios = [rmse(r["master"], "pf_contact") / rmse(r["master"], "hold") for r in offline]
    assert np.mean(ratios) < 0.7 and max(ratios) < 0.8, ratios


@pytest.mark.slow
def test_live_run_agrees_with_offline(live, offline):
    """Same cores, same delay model: the live run's figures lie within the spread of offline seeds."""
    for key, get in (("motion hold RMSE", lambda r: rmse(r["slave"], "hold")),
                     ("motion kf RMSE", lambda r: rmse(r["slave"], "kf")),
                     ("force hold RMSE", lambda r: rmse(r["master"], "hold")),
                     ("motion delay mean", lambda r: r["slave"]["delay_ms"]["mean"])):
        ref = np.array([get(r) for r in offline])
        got = get(live["metrics"])
        lo, hi = ref.min() * 0.6, ref.max() * 1.6
        assert lo <= got <= hi, f"{key}: live {got:.4g} outside offline [{ref.min():.4g}, {ref.max():.4g}] ±60 %"


@pytest.mark.slow
def test_offline_on_a_live_runs_delays_meets_them(live, tmp_path):
    """--delays-from a live run: the offline run meets the delays that run's proxy applied in the
    master's 5 s (each direction's median within 5 %, at least 1.5 ms: the offline run's samples meet
    the applied delays at its own times, and on a fresh clone under load one median came out 1.6 ms
    off; lee2010's 5 s windows differ by ~10 ms) and reports the live figures beside its own."""
    import csv
    out = tmp_path / "pair.json"
    p = subprocess.run([sys.executable, "-m", "dashboards", "offline", "--delays-from", str(live["dir"]),
                        "--summary-json", str(out)], capture_output=True, text=True, timeout=120, env=ENV)
    assert p.returncode == 0, p.stderr[-2000:]
    (pair,) = json.loads(out.read_text())["pairs"]
    off, got = pair["offline_result"], live["metrics"]
    assert off["seed"] == got["seed"] and off["master"]["closed_loop"]["closed"]
    d = live["dir"]
    t0 = got["master"]["t0_monotonic_s"] - json.loads((d / "netem.json").read_text())["epoch_monotonic_s"]
    rows = list(csv.DictReader(open(d / "netem.csv")))
    for side, direction in (("master", "down"), ("slave", "up")):
        applied = [float(r["scheduled_s"]) - float(r["arrival_s"]) for r in rows
                   if r["direction"] == direction and r["scheduled_s"] and t0 <= float(r["arrival_s"]) < t0 + 5]
        want = 1e3 * np.median(applied)
        assert abs(off[side]["delay_ms"]["p50"] - want) < max(1.5, 0.05 * want), (off[side]["delay_ms"], want)
    assert f"pf_contact live {pair['live']['master pf_contact'][0]:.3f}" in p.stdout


def test_offline_replays_trace_delays_from_the_masters_start(tmp_path):
    """A live run's record, synthetic: down delays 20 ms until 1 s after the proxy started, 80 ms after;
    the master started 0.5 s after the proxy, so offline (time 0 = the master's start) the step is at 0.5 s."""
    from dashboards.runs.offline import live_network
    rows = ["direction,index,arrival_s,scheduled_s,departure_s,size,fate"]
    for k in range(3000):
        t = k * 1e-3
        d = 0.020 if t < 1.0 else 0.080
        rows += [f"up,{k},{t:.7f},{t + 0.030:.7f},{t + 0.030:.7f},120,forwarded",
                 f"down,{k},{t:.7f},{t + d:.7f},{t + d:.7f},112,forwarded"]
    (tmp_path / "netem.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "netem.json").write_text(json.dumps({"epoch_monotonic_s": 100.0}))
    (tmp_path / "master.json").write_text(json.dumps({"t0_monotonic_s": 100.5, "seed": 3, "scenario": "lee2010",
                                                      "closed_loop": {"closed": False}}))
    (tmp_path / "metrics.json").write_text(json.dumps({"particles": 50}))
    net = live_network(tmp_path)
    assert (net["seed"], net["particles"], net["closed_loop"]) == (3, 50, False)
    r = run_offline(OfflineConfig(seed=3, duration=1.0, preset=None, up=net["up"], down=net["down"],
                                  epoch=net["epoch"], particles=50, keep_series=True,
                                  master={"predictors": ("hold",)}, slave={"predictors": ("hold",)}))
    down = np.asarray(r["series"]["delay_down"])        # one per force sample, sent every ms from t = 0
    assert np.allclose(down[:490], 0.020) and np.allclose(down[510:990], 0.080)
    assert np.allclose(r["series"]["delay_up"], 0.030)


@pytest.mark.slow
def test_demo_on_several_seeds_tabulates_each_and_their_mean(tmp_path):
    """--seeds 2: two demos on consecutive seeds, each with its own run directory, and demos.md whose
    mean row is the mean of the runs' own pf_contact / hold-last."""
    from dashboards.viz.report import hold_ratios
    p = subprocess.run([sys.executable, "-m", "dashboards", "demo", "--out", str(tmp_path), "--no-record",
                        "--seed", "7", "--seeds", "2", "--duration", "1.5"],
                       capture_output=True, text=True, timeout=2 * DEMO_TIMEOUT, env=ENV)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    (out,) = tmp_path.iterdir()
    runs = json.loads((out / "demos.json").read_text())
    assert [r["seed"] for r in runs] == [7, 8]
    assert sorted(d.name for d in out.iterdir() if d.is_dir()) == sorted(r["run"] for r in runs)
    for r in runs:
        assert json.loads((out / r["run"] / "metrics.json").read_text())["master"] == r["master"]
    mean = sum(hold_ratios(r["master"])["pf_contact"] for r in runs) / 2
    md = (out / "demos.md").read_text()
    assert f"| **mean** | **{mean:.3g}** |" in md and md.count("\n| 7 |") == md.count("\n| 8 |") == 1
    for what, key in (("overruns", lambda lp: lp["overruns"]), ("p99", lambda lp: lp["period_error_us"]["p99"]),
                      ("work", lambda lp: lp["work_us"]["p99"])):
        mid = [f"{np.median([key(r[side]['loop']) for r in runs]):.0f}" for side in ("master", "slave")]
        assert f"median {mid[0]} / {mid[1]} |" in md, (what, mid)


def _fitting_processes() -> dict[int, int]:
    """pid -> parent pid of every fitting process on this machine (predict.selfcal.FitProcess)."""
    out = {}
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and b"serve_fits" in (d / "cmdline").read_bytes():
                stat = (d / "stat").read_text().rsplit(")", 1)[1].split()
                if stat[0] != "Z":
                    out[int(d.name)] = int(stat[1])
        except OSError:
            continue
    return out


def _replica_follows(master: dict, slave: dict) -> None:
    """The master's command replica predicts with the slave's motion model: the last one the slave
    adopted, or the one before when the slave adopted it within the announcement's way back."""
    applied, followed = slave["pf"]["refits_applied"], master["replica"]["followed"]
    assert applied - 1 <= followed <= applied, (slave["pf"], master["replica"])
    assert master["replica"]["rejected_announcements"] == 0


@pytest.mark.slow
def test_live_defaults_calibrate_both_sides_and_the_replica_follows_the_slave(live):
    """The demo with its defaults: both sides fit their streams; the slave announces each motion model
    it adopts and the master's command replica follows it (docs/predict.md#self-calibration)."""
    master, slave = live["metrics"]["master"], live["metrics"]["slave"]
    assert master["pf"]["fits"] >= 1 and slave["pf"]["fits"] >= 1, (master["pf"], slave["pf"])
    _replica_follows(master, slave)


def test_live_calibration_fits_in_child_processes_that_end_with_the_run(tmp_path):
    """Master and slave fit their streams in fitting processes while the loops run (fits reach both
    summaries, and the slave's adopted models the master's replica), and none of those processes
    outlives the run."""
    before = _fitting_processes()
    run = run_demo(tmp_path, "--no-record", "--calibrate", "on", "--seed", "3", "--duration", "4")
    master, slave = run["metrics"]["master"], run["metrics"]["slave"]
    assert master["pf"]["fits"] >= 1 and slave["pf"]["fits"] >= 1, (master["pf"], slave["pf"])
    _replica_follows(master, slave)
    deadline = time.monotonic() + 30           # one may be finishing a fit when its parent ends
    while (left := {pid: ppid for pid, ppid in _fitting_processes().items() if pid not in before}) \
            and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not left, left


@pytest.mark.slow
def test_live_replica_follows_the_motion_models_a_calibrating_slave_announces(tmp_path):
    """Both sides start from a motion model far from the stream's (q 1e-6, tau_v 3 s): the slave's fits
    replace it, and each model it adopts reaches the master over the link (MODEL datagrams, through
    the proxy) and its command replica predicts with it."""
    import signal
    from support import system
    bad = tmp_path / "motion.toml"
    bad.write_text('model = "motion"\n[params]\nq = 1e-6\ntau_v = 3.0\n')
    args = ("--params", str(bad), "--calibrate", "on")
    n, s, m, _ = system(tmp_path, slave_args=args, master_args=args, master_duration=5.0)
    assert m.wait(60) == 0, m.text()[-3000:]
    assert s.stop(signal.SIGTERM) == 0 and n.stop(signal.SIGINT) == 0
    master, slave = m.summary(), s.summary()
    assert slave["pf"]["refits_applied"] >= 1, slave["pf"]
    _replica_follows(master, slave)
    assert master["replica"]["followed"] >= 1
    if master["replica"]["followed"] == slave["pf"]["refits_applied"]:     # the last one: the very model
        fitted = {**{"q": 1e-6, "tau_v": 3.0}, **slave["pf"]["fitted"]}
        for k in ("q", "tau_v", "sigma"):              # tau_v None: a fit may choose constant velocity
            got, want = master["replica"]["fitted"][k], fitted[k]
            assert got == want if want is None else got == pytest.approx(want, rel=1e-12), (k, got, want)


@pytest.mark.slow
def test_demo_with_recorder_writes_a_verified_recording(tmp_path):
    from support import rows_per_entity, verify
    res = run_demo(tmp_path, "--duration", "2")
    rrd = res["dir"] / "session.rrd"
    verify(rrd)
    rows, static = rows_per_entity(rrd)
    for entity in ("/master/force/pred/pf_contact", "/slave/motion/pred/pf", "/slave/arm/points",
                   "/netem/delay/up_ms", "/netem/delay/down_ms", "/master/motion/sent"):
        assert rows.get(entity, 0) > 0, f"{entity} missing; have {sorted(rows)}"
    assert rows["/master/motion/sent"] == pytest.approx(100, abs=3)       # 50 Hz × 2 s
    assert any(s.startswith("/world/scene") for s in static)
    assert "Recording:" in res["stdout"]
    # the master opens its telemetry before the handshake: no force sample waits in its socket for the
    # session to open (it did, 0.1-0.8 s, and a summary showed 857 ms force delays on a 160 ms path)
    assert res["metrics"]["master"]["delay_ms"]["max"] < 400


def test_offline_driver_is_deterministic_and_scores_every_predictor():
    cfg = OfflineConfig(seed=3, duration=1.2)
    a, b = run_offline(cfg), run_offline(cfg)
    for side in ("master", "slave"):
        assert a[side]["predictors"] == b[side]["predictors"]
    assert set(a["master"]["predictors"]) == {"pf_contact", "rls_contact", "pf", "kf", "ekf", "hold"}
    assert set(a["slave"]["predictors"]) == {"pf", "kf", "ekf", "hold"}
    c = run_offline(OfflineConfig(seed=4, duration=1.2))
    assert c["slave"]["predictors"] != a["slave"]["predictors"]


def test_offline_driver_applies_loss_from_the_spec():
    r = run_offline(OfflineConfig(seed=1, duration=2.0, preset=None, both="delay 20ms loss 30%",
                                  slave={"predictors": ("hold",)}, master={"predictors": ("hold",)},
                                  master_predictor="hold", slave_predictor="hold"))
    sent, got = r["master"]["samples"]["sent"], r["slave"]["samples"]["received"]
    # 100 motion samples at 30 % loss: binomial sd ≈ 4.6; allow 4 sd
    assert abs((sent - got) - 0.3 * sent) < 4 * np.sqrt(sent * 0.3 * 0.7) + 1
    assert r["slave"]["delay_ms"]["max"] == pytest.approx(20, abs=1.5)


def test_experiment_tiny_sweep_writes_report(tmp_path):
    out = tmp_path / "t2"
    p = subprocess.run([sys.executable, "-m", "dashboards", "experiment", "table2", "--seeds", "2",
                        "--particles", "50", "100", "--duration", "1", "--jobs", "2", "--out", str(out)],
                       capture_output=True, text=True, timeout=300, env=ENV)
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads((out / "results.json").read_text())
    pf = [r for r in res["rows"] if r["predictor"] == "pf"]
    assert sorted({r["particles"] for r in pf}) == [50, 100]
    assert all(r["one_step"]["x"]["rmse"]["n"] == 2 for r in pf) and "run_info" in res
    assert (out / "table2.png").stat().st_size > 1000
    assert "| 100 |" in (out / "report.md").read_text()


def test_offline_cli_writes_the_run_it_prints(tmp_path):
    out = tmp_path / "run.json"
    p = subprocess.run([sys.executable, "-m", "dashboards", "offline", "--seed", "2", "--duration", "1.5",
                        "--summary-json", str(out)], capture_output=True, text=True, timeout=120, env=ENV)
    assert p.returncode == 0, p.stderr
    r = json.loads(out.read_text())
    assert r["mode"] == "offline" and r["seed"] == 2 and r["duration_s"] == 1.5
    assert f"pf_contact {r['master']['predictors']['pf_contact']['full']['rmse']:.3f} N" in p.stdout


def test_offline_cli_takes_model_parameter_files(tmp_path):
    """--params: the file's parameters reach the run (the CLI's figures are those of the same run given
    them in-process, and differ from the defaults'); a bad key is one line naming the valid ones, exit 2."""
    from predict import defaults
    from predict.replay import with_param_files
    good, bad, out = tmp_path / "contact.toml", tmp_path / "bad.toml", tmp_path / "run.json"
    good.write_text('model = "contact"\n[params]\nsigma = 0.4\nlag = 0.01\n')
    bad.write_text('model = "contact"\nnosuch = 1\n')                 # hand-written: all at the top
    # calibration off: the file's parameters as they are (calibrating, they are where the fits start)
    cli = [sys.executable, "-m", "dashboards", "offline", "--seed", "2", "--duration", "1.5", "--calibrate", "off"]
    p = subprocess.run(cli + ["--params", str(good), "--summary-json", str(out)], capture_output=True, text=True,
                       timeout=120, env=ENV)
    assert p.returncode == 0, p.stderr
    rmse = lambda r: r["master"]["predictors"]["pf_contact"]["full"]["rmse"]
    given = run_offline(OfflineConfig(seed=2, duration=1.5, model_params=with_param_files(defaults.MODELS, [good])))
    assert rmse(json.loads(out.read_text())) == rmse(given) != rmse(run_offline(OfflineConfig(seed=2, duration=1.5)))
    p = subprocess.run(cli + ["--params", str(bad)], capture_output=True, text=True, timeout=120, env=ENV)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.count("\n") == 1 and "unknown parameter nosuch for model 'contact'; valid:" in p.stderr


def test_offline_cli_scores_a_range_of_seeds_in_either_loop(tmp_path):
    """--seeds N: each run's headline, then per predictor its ratio to hold-last over the seeds, the
    same numbers as the written runs; --loop closed puts the rendered force on the hand."""
    out = tmp_path / "runs.json"
    p = subprocess.run([sys.executable, "-m", "dashboards", "offline", "--seed", "5", "--seeds", "2", "--duration",
                        "1.5", "--loop", "closed", "--summary-json", str(out)], capture_output=True, text=True,
                       timeout=180, env=ENV)
    assert p.returncode == 0, p.stderr
    r = json.loads(out.read_text())
    assert [x["seed"] for x in r["runs"]] == [5, 6] and all(x["master"]["closed_loop"]["closed"] for x in r["runs"])
    want = [x["master"]["predictors"]["pf_contact"]["full"]["rmse"] / x["master"]["predictors"]["hold"]["full"]["rmse"]
            for x in r["runs"]]
    assert r["ratios_to_hold"]["master pf_contact"] == pytest.approx(want)
    assert f"master pf_contact / hold-last over seeds 5-6: mean {np.mean(want):.3f}" in p.stdout
    to_kf = [x["slave"]["predictors"]["pf"]["full"]["rmse"] / x["slave"]["predictors"]["kf"]["full"]["rmse"]
             for x in r["runs"]]
    assert r["slave_pf_to_kf"] == pytest.approx(to_kf)
    assert f"slave pf / kf over seeds 5-6: mean {np.mean(to_kf):.4f}" in p.stdout


@pytest.mark.parametrize("argv", [
    ["slave", "--listen", "nonsense"],
    ["slave", "--listen", "127.0.0.1:99999"],
    ["master", "--connect", "127.0.0.1:9", "--particles", "-3"],
    ["master", "--connect", "127.0.0.1:9", "--scenario", "no-such-scenario"],
    ["dashboards", "demo", "--duration", "-1"],
    ["dashboards", "experiment", "table2", "--seeds", "0"],
    ["dashboards", "offline", "--scenario", "no-such-scenario"],
    ["dashboards", "offline", "--up", "delay banana"],
    ["dashboards", "offline", "--bench", "-1"],
    ["dashboards", "offline", "--seeds", "0"],
    ["dashboards", "offline", "--seeds", "2", "--bench", "1"],
    ["dashboards", "offline", "--delays-from", "{tmp}/no-such-run"],
    ["dashboards", "experiment", "table2", "--preset", "nope", "--out", "{tmp}/out"],
    ["dashboards", "experiment", "pf-vs-ekf", "--scenario", "nope", "--out", "{tmp}/out"],
    ["dashboards", "snapshot", "{tmp}/missing.rrd", "--out", "{tmp}/out/x.png"],
    ["slave", "--listen", "127.0.0.1:0", "--clock-offset", "nan"],
    ["master", "--connect", "127.0.0.1:9", "--clock-offset", "inf"],
])
def test_bad_arguments_exit_2_with_one_line(argv, tmp_path):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    p = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, timeout=60, env=ENV)
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr
    assert "error" in p.stderr.lower() or "no such" in p.stderr.lower()
    assert not (tmp_path / "out").exists()             # validated before any output is made


@pytest.mark.slow
def test_live_experiment_runs_over_real_processes(tmp_path):
    out = tmp_path / "live"
    p = subprocess.run([sys.executable, "-m", "dashboards", "experiment", "table2", "--live", "--seeds", "2",
                        "--particles", "100", "200", "--duration", "1.5", "--out", str(out)],
                       capture_output=True, text=True, timeout=600, env=ENV)
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads((out / "results.json").read_text())
    assert res["mode"] == "live" and res["seeds"] == [200, 201] and not res["missing"]
    pf = [r for r in res["rows"] if r["predictor"] == "pf"]
    assert sorted({r["particles"] for r in pf}) == [100, 200]
