"""CLI: python -m predict replay on generated files (format, causality, errors exit 2 without traceback)."""
import csv
import subprocess
import sys

import numpy as np
import pytest

from predict.__main__ import main


def _write(path, head, rows):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        w.writerows(rows)


def _stream(tmp_path, n=150, lose=(7, 40), swap=(20, 21)):
    rng = np.random.default_rng(0)
    st = np.arange(n) * 0.02
    val = 0.3 + 0.02 * np.sin(st * 3) + 5e-4 * rng.standard_normal(n)
    at = st + 0.06 + 0.02 * rng.random(n)
    at[swap[0]], at[swap[1]] = at[swap[1]], at[swap[0]] + 0.001      # one out-of-order arrival
    rows = [(repr(float(s)), repr(float(a)), repr(float(v)), "extra") for i, (s, a, v) in enumerate(zip(st, at, val)) if i not in lose]
    order = rng.permutation(len(rows))                                   # rows in any order
    p = tmp_path / "in.csv"
    _write(p, ["sample_time", "arrival_time", "value", "note"], [rows[i] for i in order])
    return p, st, at, val


def _read(path):
    with open(path) as fh:
        r = list(csv.reader(fh))
    return r[0], np.array(r[1:], dtype=float)


@pytest.mark.parametrize("filt", ["pf", "kf", "ekf", "hold"])
def test_replay_writes_one_row_per_tick(tmp_path, filt):
    p, st, at, val = _stream(tmp_path)
    out = tmp_path / "out.csv"
    assert main(["replay", str(p), "--filter", filt, "--rate", "100", "--out", str(out)]) == 0
    head, a = _read(out)
    assert head == ["time", "prediction"]
    t0, t1 = at[[i for i in range(st.size) if i not in (7, 40)]].min(), at.max()
    assert a[0, 0] == pytest.approx(t0) and a.shape[0] == int(np.floor((t1 - t0) * 100 + 1e-9)) + 1
    assert np.allclose(np.diff(a[:, 0]), 0.01)
    truth = 0.3 + 0.02 * np.sin(a[:, 0] * 3)
    assert np.sqrt(np.mean((a[5:, 1] - truth[5:]) ** 2)) < 0.004


def test_replay_is_causal(tmp_path):
    """Changing a value that arrives at time T changes no prediction before T."""
    p, st, at, val = _stream(tmp_path, lose=(), swap=(0, 0))
    out1, out2 = tmp_path / "a.csv", tmp_path / "b.csv"
    main(["replay", str(p), "--filter", "kf", "--rate", "200", "--out", str(out1)])
    rows = list(csv.reader(open(p)))
    k = next(i for i, r in enumerate(rows[1:], 1) if abs(float(r[0]) - st[80]) < 1e-12)
    rows[k][2] = "5.0"
    _write(p, rows[0], rows[1:])
    main(["replay", str(p), "--filter", "kf", "--rate", "200", "--out", str(out2)])
    a, b = _read(out1)[1], _read(out2)[1]
    before = a[:, 0] < at[80]
    assert np.array_equal(a[before], b[before]) and not np.array_equal(a[~before], b[~before])


def test_replay_one_step_and_contact_with_input(tmp_path):
    p, st, at, val = _stream(tmp_path)
    o1, o2 = tmp_path / "now.csv", tmp_path / "one.csv"
    main(["replay", str(p), "--filter", "kf", "--rate", "100", "--out", str(o1)])
    main(["replay", str(p), "--filter", "kf", "--rate", "100", "--one-step", "--out", str(o2)])
    assert not np.allclose(_read(o1)[1][:, 1], _read(o2)[1][:, 1])
    # contact: force from a wall at 0.31 seen through the known input u
    t = np.arange(0, 2, 1e-3)
    u = 0.30 + 0.02 * np.sin(2 * np.pi * t)
    f = -300 * np.maximum(u - 0.31, 0)
    _write(tmp_path / "f.csv", ["sample_time", "arrival_time", "value"],
           [(repr(float(a)), repr(float(a + 0.08)), repr(float(b))) for a, b in zip(t, f)])
    _write(tmp_path / "u.csv", ["time", "value"], [(repr(float(a)), repr(float(b))) for a, b in zip(t, u)])
    oc = tmp_path / "c.csv"
    assert main(["replay", str(tmp_path / "f.csv"), "--model", "contact", "--input", str(tmp_path / "u.csv"),
                 "--param", "sigma=0.1", "--rate", "1000", "--out", str(oc)]) == 0
    c = _read(oc)[1]
    truth = -300 * np.maximum(np.interp(c[:, 0], t, u) - 0.31, 0)
    hold = np.interp(c[:, 0] - 0.08, t, f)
    late = c[:, 0] > 1.0
    assert np.sqrt(np.mean((c[late, 1] - truth[late]) ** 2)) < np.sqrt(np.mean((hold[late] - truth[late]) ** 2)) / 3


@pytest.mark.parametrize("content,extra,msg", [
    (None, [], "no such file"),
    ("a,b\n1,2\n", [], "lacks"),
    ("sample_time,arrival_time,value\n", [], "no data rows"),
    ("sample_time,arrival_time,value\n0,x,1\n", [], "bad row"),
    ("sample_time,arrival_time,value\n0,0.1,1\n", ["--rate", "0"], "--rate"),
    ("sample_time,arrival_time,value\n0,0.1,1\n", ["--model", "contact"], "needs --input"),
    ("sample_time,arrival_time,value\n0,0.1,1\n", ["--param", "q"], "KEY=VALUE"),
    ("sample_time,arrival_time,value\n0,0.1,1\n", ["--obs-noise", "gamma:2"], "--obs-noise"),
    ("sample_time,arrival_time,value\n0,0.1,1\n", ["--particles", "many"], "--particles"),
])
def test_replay_bad_input_exits_2_with_one_line(tmp_path, content, extra, msg):
    p = tmp_path / "in.csv"
    if content is not None:
        p.write_text(content)
    r = subprocess.run([sys.executable, "-m", "predict", "replay", str(p), "--out", str(tmp_path / "o.csv"), *extra],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert msg in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_fit_writes_toml_that_replay_and_the_slave_take(tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(0, 6, 0.02)
    y = 0.3 + 0.03 * np.sin(2 * np.pi * 0.4 * t) + rng.normal(0, 5e-4, t.size)
    src = tmp_path / "in.csv"
    src.write_text("sample_time,arrival_time,value\n" + "".join(f"{a},{a + 0.08},{b}\n" for a, b in zip(t, y))
                   + "6.1,6.2,nan\n6.2,6.1,0.3\n")
    p = subprocess.run([sys.executable, "-m", "predict", "fit", str(src)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "line 303: arrival_time 6.1 is before sample_time 6.2" in p.stderr       # arrival before sample time, named
    src.write_text(src.read_text().replace("6.2,6.1,0.3\n", ""))
    p = subprocess.run([sys.executable, "-m", "predict", "fit", str(src)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "1 non-finite rows dropped" in p.stdout and 'model = "motion"' in p.stdout
    toml = tmp_path / "p.toml"
    toml.write_text(p.stdout)
    from predict.replay import load_model_params
    params = load_model_params([toml])["motion"]
    assert set(params) == {"q", "tau_v", "sigma"} and 3e-4 < params["sigma"] < 8e-4
    r = subprocess.run([sys.executable, "-m", "predict", "replay", str(src), "--params", str(toml), "--calibrate", "off",
                        "--out", str(tmp_path / "o.csv")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "dropped 1 input rows" in r.stdout, r.stderr
    out = np.loadtxt(tmp_path / "o.csv", delimiter=",", skiprows=1)
    assert np.isfinite(out).all()


def test_a_fitted_skewed_noise_law_round_trips_through_the_toml(tmp_path):
    """On Gamma sensor noise `predict fit` writes the law as a spec string; --params reads it back into
    the same law, and a malformed one exits 2 naming the file."""
    from predict.models import GammaNoise
    from predict.replay import load_params
    rng = np.random.default_rng(3)
    t = np.arange(3000) * 0.01
    y = 0.02 * np.sin(2 * np.pi * 0.3 * t) + rng.gamma(2.0, 3.5e-4, t.size) - 7e-4
    src = tmp_path / "in.csv"
    src.write_text("sample_time,arrival_time,value\n" + "".join(f"{a},{a + 0.08},{b}\n" for a, b in zip(t, y)))
    p = subprocess.run([sys.executable, "-m", "predict", "fit", str(src)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and 'obs_noise = "gamma:' in p.stdout, p.stdout + p.stderr
    toml = tmp_path / "p.toml"
    toml.write_text(p.stdout)
    law = load_params(toml)["obs_noise"]
    assert isinstance(law, GammaNoise) and law.centred and law.outliers > 0 and 1.2 < law.shape < 3.5
    bad = tmp_path / "bad.toml"
    bad.write_text('model = "motion"\n[params]\nobs_noise = "gamma:2"\n')
    r = subprocess.run([sys.executable, "-m", "predict", "replay", str(src), "--params", str(bad),
                        "--out", str(tmp_path / "o.csv")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and f"--params {bad}: obs_noise" in r.stderr, r.stderr


def test_a_summary_with_a_fitted_noise_law_is_written_as_its_spec(tmp_path):
    """A calibrating filter's diagnostics hold the law it fitted; the run summaries (`offline --calibrate
    on --summary-json`) write it as the spec --params reads, not crash on it."""
    import json
    from netem.link.runtime import write_json
    from predict.models import GammaNoise
    from predict.replay import parse_noise
    law = GammaNoise(2.0, 3e-4, outliers=0.01)
    out = tmp_path / "s.json"
    write_json(str(out), {"fitted": {"obs_noise": law}})
    assert parse_noise(json.loads(out.read_text())["fitted"]["obs_noise"]) == law


@pytest.mark.parametrize("module, args", [("predict", ["families", "--kind", "contact", "--seeds", "3000", "3003"]),
                                          ("dashboards", ["offline", "--seeds", "3", "--duration", "1"])])
def test_a_reader_that_stops_reading_ends_the_command_quietly(module, args):
    """``... | head -1``: the first line is read and the pipe closed; the command ends with status 1 and
    no traceback (it printed one per line it could not write)."""
    p = subprocess.Popen([sys.executable, "-m", module, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert p.stdout.readline()
    p.stdout.close()
    _, err = p.communicate(timeout=300)
    assert p.returncode == 1 and b"Traceback" not in err, err.decode()[-2000:]
