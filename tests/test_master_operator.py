"""Operator models: minimum-jerk path, tremor spectrum/RMS, trace replay, hand impedance."""

import math

import numpy as np
import pytest

from master.operator import HandImpedance, MinimumJerkPath, Operator, TraceReplay, Tremor, min_jerk
from master.scenario import TremorSpec, Waypoint, load_scenario


def quintic(p0, p1, T, t):
    tau = t / T
    D = p1 - p0
    pos = p0 + D * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    vel = D / T * (30 * tau**2 - 60 * tau**3 + 30 * tau**4)
    acc = D / T**2 * (60 * tau - 180 * tau**2 + 120 * tau**3)
    return pos, vel, acc


def test_min_jerk_matches_closed_form_quintic():
    p0 = np.array([-0.02, 0.01, 0.0, 0.1])
    p1 = np.array([0.04, -0.03, 0.02, -0.2])
    T = 0.7
    path = MinimumJerkPath(p0, [Waypoint(tuple(p1), T, 0.5)], initial_hold=0.3)
    t = np.linspace(0.0, T, 701)
    pos, vel, acc = path.evaluate(0.3 + t)
    for j in range(4):
        ep, ev, ea = quintic(p0[j], p1[j], T, t)
        np.testing.assert_allclose(pos[:, j], ep, atol=1e-12)
        np.testing.assert_allclose(vel[:, j], ev, atol=1e-10)
        np.testing.assert_allclose(acc[:, j], ea, atol=1e-9)
    # zero velocity and acceleration at both waypoints, and during the holds
    for tt in (0.0, 0.15, 0.3, 0.3 + T, 0.3 + T + 0.25):
        _, v, a = path.evaluate(tt)
        assert np.allclose(v, 0.0, atol=1e-12) and np.allclose(a, 0.0, atol=1e-9)
    # peak speed 1.875 D / T at mid-time
    _, v_mid, _ = path.evaluate(0.3 + T / 2)
    np.testing.assert_allclose(v_mid, 1.875 * (p1 - p0) / T, rtol=1e-12)
    speed = np.linalg.norm(vel[:, :3], axis=1)
    assert abs(t[np.argmax(speed)] - T / 2) <= 1e-3
    np.testing.assert_allclose(speed.max(), 1.875 * np.linalg.norm((p1 - p0)[:3]) / T, rtol=1e-6)
    # peak acceleration 10/sqrt(3) D/T^2 at tau = 1/2 -+ sqrt(3)/6
    np.testing.assert_allclose(np.abs(acc[:, 0]).max(), 10 / math.sqrt(3) * abs(p1[0] - p0[0]) / T**2,
                               rtol=1e-4)
    # velocity is the derivative of position (numerically)
    np.testing.assert_allclose(np.gradient(pos[:, 0], t)[5:-5], vel[5:-5, 0], atol=1e-4)


def test_min_jerk_profile_normalised():
    s, ds, dds = min_jerk(np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(s, [0.0, 0.5, 1.0])
    np.testing.assert_allclose(ds, [0.0, 1.875, 0.0])
    np.testing.assert_allclose(dds, [0.0, 0.0, 0.0], atol=1e-12)


def test_path_repeats_and_holds_after_end():
    wps = [Waypoint((0.01, 0, 0, 0), 0.5, 0.1), Waypoint((0.0, 0, 0, 0), 0.5, 0.1)]
    path = MinimumJerkPath((0, 0, 0, 0), wps, repeat=True, duration=3.0)
    assert path.end_time >= 3.0
    p1 = path.position(np.array([0.25, 1.45, 2.65]))  # mid-move of the first segment of each cycle
    np.testing.assert_allclose(p1[:, 0], [0.005] * 3, atol=1e-12)
    last = path.position(100.0)
    np.testing.assert_allclose(last, path.p1[-1])
    np.testing.assert_allclose(path.position(-1.0), [0, 0, 0, 0])


def _spectrum_peak_and_rms(x, fs):
    f = np.fft.rfftfreq(x.size, 1 / fs)
    P = np.abs(np.fft.rfft(x - x.mean())) ** 2
    return f[np.argmax(P)], P, f


@pytest.mark.parametrize("seed", [0, 1, 2, 7])
def test_tremor_spectrum_in_band_and_rms_in_range(seed):
    spec = TremorSpec(True, (5e-5, 2e-4), (8.0, 12.0), 8, 0.0)
    tr = Tremor(spec, 5.0, np.random.default_rng(seed))
    fs = 1000.0
    t = np.arange(0.0, 5.0, 1 / fs)
    x = tr.offset(t)
    for a in range(3):
        peak, P, f = _spectrum_peak_and_rms(x[:, a], fs)
        assert 8.0 <= peak <= 12.0
        band = (f >= 7.5) & (f <= 12.5)
        assert P[band].sum() / P.sum() > 0.95       # the power is in the tremor band
        rms = np.sqrt(np.mean(x[:, a] ** 2))
        assert 5e-5 <= rms <= 2e-4
        np.testing.assert_allclose(rms, tr.rms, rtol=1e-9)
    np.testing.assert_allclose(x[:, 3], 0.0)         # roll_rms = 0


def test_tremor_deterministic_per_seed_and_axes_independent():
    spec = TremorSpec(True, (1e-4, 1e-4), (8.0, 12.0), 8, 0.0)
    t = np.arange(0.0, 2.0, 1e-3)
    a = Tremor(spec, 5.0, np.random.default_rng(3)).offset(t)
    b = Tremor(spec, 5.0, np.random.default_rng(3)).offset(t)
    c = Tremor(spec, 5.0, np.random.default_rng(4)).offset(t)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert abs(np.corrcoef(a[:, 0], a[:, 1])[0, 1]) < 0.5
    # scalar evaluation equals the vectorised one
    np.testing.assert_allclose(Tremor(spec, 5.0, np.random.default_rng(3)).offset(0.123), a[123])


def test_operator_from_scenario_lee2010():
    sc = load_scenario("lee2010")
    op = Operator.from_scenario(sc, seed=5)
    assert op.duration == 5.0
    t = np.arange(0.0, 5.0, 1e-3)
    intended = op.intended(t)
    pos = op.position(t)
    tremor = pos - intended
    rms = np.sqrt(np.mean(tremor[:, :3] ** 2, axis=0))
    assert np.all((rms >= sc.tremor.rms[0]) & (rms <= sc.tremor.rms[1] * (1 + 1e-9)))
    np.testing.assert_allclose(intended[0], [-0.02, 0, 0, 0])
    assert intended[:, 0].max() == pytest.approx(0.05)
    assert intended[:, 1].max() == pytest.approx(0.05)
    # at least two contact onsets and releases of the commanded slave x against the wall
    slave_x = intended[:, 0] + sc.map.offset[0]
    inc = (slave_x > 0.335).astype(int)
    assert np.sum(np.diff(inc) == 1) >= 2 and np.sum(np.diff(inc) == -1) >= 2
    # the same seed gives the same operator; the default seed is the scenario's
    np.testing.assert_array_equal(Operator.from_scenario(sc, seed=5).position(t), pos)
    np.testing.assert_array_equal(Operator.from_scenario(sc).position(t),
                                  Operator.from_scenario(sc, seed=sc.seed).position(t))
    # step() without a hand impedance is position()
    np.testing.assert_array_equal(op.step(1.234, 1e-3, np.zeros(3)), op.position(1.234))


def test_free_scenario_never_reaches_the_wall():
    sc = load_scenario("free")
    op = Operator.from_scenario(sc)
    t = np.arange(0.0, sc.duration, 1e-3)
    slave_x = op.position(t)[:, 0] * sc.map.scale + sc.map.offset[0]
    assert slave_x.max() < 0.335 - 0.01


# ---------------------------------------------------------------- trace replay


def _write(tmp_path, text, name="trace.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_trace_replay_interpolates_and_holds(tmp_path):
    p = _write(tmp_path, "time,x,y,z,roll\n0,0,0,0,0\n1,0.01,-0.02,0.004,0.5\n2,0.01,0,0,0\n")
    tr = TraceReplay.from_csv(p)
    np.testing.assert_allclose(tr.position(0.5), [0.005, -0.01, 0.002, 0.25])
    np.testing.assert_allclose(tr.position(-1.0), [0, 0, 0, 0])
    np.testing.assert_allclose(tr.position(5.0), [0.01, 0, 0, 0])
    _, v, _ = tr.evaluate(0.5)
    np.testing.assert_allclose(v, [0.01, -0.02, 0.004, 0.5])
    assert tr.duration == 2.0


@pytest.mark.parametrize("text, match", [
    ("t,x,y,z,roll\n0,0,0,0,0\n1,0,0,0,0\n", "header"),
    ("", "header"),
    ("time,x,y,z,roll\n0,0,0,0,0\n", "at least 2"),
    ("time,x,y,z,roll\n0,0,0,0,0\n1,0,0,0\n", "line 3: expected 5 columns"),
    ("time,x,y,z,roll\n0,0,0,0,0\n1,a,0,0,0\n", "line 3: not a number"),
    ("time,x,y,z,roll\n0,0,0,0,0\n1,nan,0,0,0\n", "line 3: values must be finite"),
    ("time,x,y,z,roll\n0,0,0,0,0\n0,0,0,0,0\n", "line 3: .*strictly increasing"),
    ("time,x,y,z,roll\n0,0,0,0,0\n1,12.5,0,0,0\n", "line 3: x = 12.5 is outside the device workspace"),
])
def test_trace_replay_bad_files(tmp_path, text, match):
    p = _write(tmp_path, text)
    with pytest.raises(ValueError, match=match) as e:
        TraceReplay.from_csv(p)
    assert str(p) in str(e.value)


def test_trace_missing_file(tmp_path):
    with pytest.raises(ValueError, match="cannot open trace"):
        TraceReplay.from_csv(tmp_path / "nope.csv")


# ---------------------------------------------------------------- hand impedance


def test_hand_impedance_static_deflection_and_free_tracking():
    hand = HandImpedance(mass=1.0, stiffness=400.0, damping=28.0)
    dt = 1e-3
    target = np.array([0.01, 0.0, 0.0, 0.2])
    for i in range(3000):
        pos = hand.step(i * dt, dt, target, [-2.0, 1.0, 0.0])
    # steady force F displaces the hand by F / k
    np.testing.assert_allclose(pos - target, [-2.0 / 400, 1.0 / 400, 0.0, 0.0], atol=1e-7)
    # released: it returns to the intended path (damped)
    for i in range(3000):
        pos = hand.step(3 + i * dt, dt, target, np.zeros(3))
    np.testing.assert_allclose(pos, target, atol=1e-7)
    # zero force from rest: exactly the intended pose
    h2 = HandImpedance()
    np.testing.assert_array_equal(h2.step(0.0, dt, target, np.zeros(3)), target)


def test_hand_impedance_matches_continuous_solution_and_bad_input():
    m, k, b = 1.0, 400.0, 28.0
    hand = HandImpedance(m, k, b)
    F = 3.0
    dt = 1e-3
    xs = [hand.step(i * dt, dt, np.zeros(4), [F, 0, 0])[0] for i in range(1, 301)]
    # underdamped step response of m e'' + b e' + k e = F
    wn = math.sqrt(k / m)
    z = b / (2 * math.sqrt(k * m))
    wd = wn * math.sqrt(1 - z * z)
    t = np.arange(1, 301) * dt
    exact = F / k * (1 - np.exp(-z * wn * t) * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t)))
    np.testing.assert_allclose(xs, exact, atol=1e-10)
    # a non-finite force is ignored; wrong shapes and dt are errors
    e0, ed0 = hand.e.copy(), hand.ed.copy()
    ref = HandImpedance(m, k, b)
    ref.e, ref.ed = e0.copy(), ed0.copy()
    got = hand.step(1.0, dt, np.zeros(4), [np.nan, 0, 0])   # treated as zero force
    np.testing.assert_allclose(got, ref.step(1.0, dt, np.zeros(4), [0, 0, 0]))
    with pytest.raises(ValueError, match="3 components"):
        hand.step(1.0, dt, np.zeros(4), [1.0, 2.0])
    with pytest.raises(ValueError, match="dt"):
        hand.step(1.0, 0.0, np.zeros(4), [0, 0, 0])
    with pytest.raises(ValueError):
        HandImpedance(mass=0.0)


def test_operator_with_hand_pushed_back_by_the_wall(tmp_path):
    src = load_scenario("lee2010").path
    text = open(src).read().replace("[operator.hand]\nenabled = false", "[operator.hand]\nenabled = true")
    p = tmp_path / "hand.toml"
    p.write_text(text)
    sc = load_scenario(p)
    op = Operator.from_scenario(sc)
    assert op.hand is not None
    dt = 1e-3
    # the device pushes the hand with -3 N in x (as the wall would): the hand sits 7.5 mm back
    for i in range(2000):
        pos = op.step(i * dt, dt, [-3.0, 0.0, 0.0])
    t_end = 1999 * dt
    dev = pos - op.position(t_end)
    assert dev[0] == pytest.approx(-3.0 / 400.0, abs=3e-4)
    assert abs(dev[1]) < 1e-3


@pytest.mark.parametrize("seed", [0, 7, 123])
def test_tabulated_positions_equal_the_per_tick_ones_exactly(seed):
    """The offline driver's block evaluation (Operator.tabulate) must not change a single bit."""
    from master.scenario import load_scenario
    sc = load_scenario("lee2010")
    plain = Operator.from_scenario(sc, seed=seed)
    fast = Operator.from_scenario(sc, seed=seed)
    fast.tabulate(1e-3, block=97)                  # a block that does not divide the run
    for k in list(range(0, 5000, 7)) + [4999, 5000]:
        t = k * 1e-3
        np.testing.assert_array_equal(fast.position(t), plain.position(t))
    off_grid = 1.2345678
    np.testing.assert_array_equal(fast.position(off_grid), plain.position(off_grid))
    with pytest.raises(ValueError, match="tabulate"):
        fast.tabulate(0.0)
