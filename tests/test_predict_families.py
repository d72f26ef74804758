"""The predictors with their defaults (self-calibration on) on random families of streams drawn on
seeds never used for tuning (tuning seeds: 1000-1014; motion is scored on 2000+, contact on 3000+):
other motion amplitudes, speeds, rates and sensors, soft and stiff walls on any axis in either sensor
sign convention, heavy-tailed delays of 40-250 ms, bursty loss (predict/families.py)."""
from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from predict import defaults, make
from predict.families import best_cv_kf, contact_stream, motion_stream, score
from predict.fit import fit_contact, fit_dynamics

MOTION_SEEDS = [*range(2000, 2006), *range(4000, 4020)]
CONTACT_SEEDS = range(3000, 3006)     # 2000-2005 were looked at while the contact fit was tuned


def _calibrated(model, seed, dim=3):
    return make("pf", model=model, dim=dim, seed=seed, calibrate=True)


@functools.cache
def _motion_pf(seed):
    """(stream, its full-delay RMSE with the self-calibrating PF, that PF) of a motion seed."""
    s = motion_stream(seed)
    p = _calibrated("motion", seed)
    return s, score(p, s), p


def test_motion_with_defaults_is_near_a_kf_grid_searched_on_the_stream():
    """20 s streams; the KF's q is grid-searched on the whole stream and scored against the truth
    (hindsight the causal fit does not have)."""
    ratios, vs_hold = [], []
    for seed in MOTION_SEEDS:
        s, pf, _ = _motion_pf(seed)
        kf, _ = best_cv_kf(s)
        ratios.append(pf / kf)
        vs_hold.append(pf / score(make("hold", dim=3), s))
    print("motion PF / best CV-KF:", np.round(ratios, 2), "median", np.median(ratios), "PF / hold:",
          np.round(vs_hold, 2))
    # measured on these seeds: median 1.02, max 1.47; PF / hold-last at most 1.02 (seed 2005: 1.4 mm
    # noise, 176 ms delays and a 2 s outage at 1 s, where even the hindsight KF barely beats holding)
    assert np.median(ratios) <= 1.1 and max(ratios) <= 1.6, ratios
    assert max(vs_hold) <= 1.1, vs_hold


def test_on_skewed_noise_the_pf_beats_the_kf_with_the_same_fit():
    """The family's streams with Gamma sensor noise: the PF fits the noise law (skewness from second
    differences) and weighs samples by it; the self-calibrating KF (the EKF of a linear model) has the
    same dynamics fit and sees only the noise's mean and variance."""
    ratios, laws = [], []
    for seed in MOTION_SEEDS:
        s, pf, p = _motion_pf(seed)
        if s.info["noise"] != "gamma":
            continue
        ratios.append(pf / score(make("kf", model="motion", dim=3, calibrate=True), s))
        laws.append(p.params.get("obs_noise") is not None)
    print("gamma-noise PF / KF:", np.round(ratios, 3), "noise law fitted:", laws)
    # measured on these 9 seeds: 0.83-1.012, geometric mean 0.956; a Gamma law fitted on 7 (on the
    # other two the fitted sigma is mostly unmodelled movement, which is not skewed)
    assert math.exp(np.mean(np.log(ratios))) <= 0.98 and max(ratios) <= 1.05, ratios
    assert sum(laws) >= len(laws) / 2, laws


def test_a_stream_with_little_to_predict_is_not_harmed():
    """A hand holding still with tremor: prediction has little to work on."""
    vs_hold = []
    for seed in MOTION_SEEDS[:6]:
        s = motion_stream(seed, tremor_only=True)
        vs_hold.append(score(_calibrated("motion", seed), s) / score(make("hold", dim=3), s))
    print("tremor PF / hold:", np.round(vs_hold, 2))
    assert max(vs_hold) <= 1.0, vs_hold


def test_contact_in_either_sign_convention_beats_hold_last():
    """Scored from 1 s after the first contact sample arrived: before that no predictor can know the
    wall (on these 8 s streams that first press alone is 0.2-0.5 of hold-last's whole error)."""
    ratios, signs = [], []
    for seed in CONTACT_SEEDS:
        for sign in (1.0, -1.0):
            s = contact_stream(seed, sign=sign)
            learned = s.info["first_contact_s"] + 1.0
            p = _calibrated("contact", seed)
            r = score(p, s, warmup=learned) / score(make("hold", dim=3), s, warmup=learned)
            ratios.append(r)
            signs.append(p.contact_seen and p.sign == sign)
    print("contact PF / hold:", np.round(ratios, 2))
    assert all(signs), signs                            # contact seen, the sign convention detected
    # measured on these seeds: median 0.085, max 0.10 (tuning seeds 1000-1014: median 0.09, max 0.15;
    # 3000-3020: 0.08, 0.22; 8000-8029: 0.08, 0.19; 9000-9039: 0.09, 0.14)
    assert max(ratios) <= 0.35, ratios


def test_the_contact_family_presses_as_deep_as_it_says():
    """Every press reaches 0.9-1 of the drawn peak force, soft wall or stiff (the family once pressed a
    fixed travel, which never reached a stiff wall)."""
    for seed in range(3000, 3020):
        s = contact_stream(seed)
        peak = np.max(np.abs(s.truth(np.arange(0.0, 8.0, 1e-3))))
        assert 0.9 * s.info["peak_n"] <= peak <= s.info["peak_n"] * (1 + 1e-9), (seed, peak, s.info)
        assert math.isfinite(s.info["first_contact_s"])


def _model_stream(seed=7, n=3000, q=0.05, tau=0.4, sigma=3e-4, dt=0.01):
    """(t, y) drawn from the motion model itself (integrated OU velocity, white acceleration q, noise
    sigma) on 3 axes."""
    rng = np.random.default_rng(seed)
    e = math.exp(-dt / tau)
    x, v = np.zeros((n, 3)), np.zeros(3)
    for i in range(1, n):
        v = e * v + math.sqrt(q * tau / 2 * (1 - e * e)) * rng.standard_normal(3)
        x[i] = x[i - 1] + v * dt
    return np.arange(n) * dt, x + rng.normal(0, sigma, x.shape)


def test_fitted_dynamics_recover_the_generating_ones():
    q, tau, sigma = 0.05, 0.4, 3e-4
    t, y = _model_stream(q=q, tau=tau, sigma=sigma)
    got = fit_dynamics(t, y, t + 0.08)
    assert got["sigma"] == pytest.approx(sigma, rel=0.15), got
    assert 0.5 < got["q"] / q < 2.0, got
    assert got["tau_v"] is not None and 0.4 < got["tau_v"] / tau < 2.5, got


@pytest.mark.parametrize("start_q", [0.05, 5e-6])
def test_self_calibration_keeps_good_start_dynamics_and_replaces_bad_ones(start_q):
    """Started at the generating dynamics a filter keeps them: its early fits predict their own few
    samples better by overfitting them, which the final prediction error discounts (before 2026-12-21
    a fit of the first samples replaced them). Started 10^4 too calm, a fit replaces them and
    recovers the generating q."""
    t, y = _model_stream(n=2000)
    start = {"q": start_q, "tau_v": 0.4, "sigma": 3e-4}
    p = make("kf", model="motion", dim=3, calibrate=True, start=start)
    for ts, ys in zip(t, y):
        p.observe(ts, ys, arrival=ts + 0.08)
    if start_q == 0.05:
        assert "q" not in p.params, p.params
    else:
        assert 0.5 < p.params["q"] / 0.05 < 2.0, p.params


@pytest.mark.parametrize("law", ["gaussian", "gamma"])
def test_the_fitted_noise_law_recovers_the_generating_one(law):
    """Gamma(2) sensor noise (skewness 1.41) is found, with its shape within [1.4, 3]; Gaussian noise
    gives no law (the Gaussian default), on a slow movement at 100 Hz."""
    rng = np.random.default_rng(9)
    n, sigma = 3000, 5e-4
    t = np.arange(n) * 0.01
    x = 0.02 * np.sin(2 * np.pi * 0.3 * t)[:, None] * np.array([1.0, 0.5, -0.7])
    noise = (rng.gamma(2.0, sigma / math.sqrt(2), x.shape) - math.sqrt(2) * sigma if law == "gamma"
             else rng.normal(0, sigma, x.shape))
    got = fit_dynamics(t, x + noise, t + 0.08)
    if law == "gaussian":
        assert "obs_noise" not in got, got
    else:
        assert 1.4 <= got["obs_noise"].shape <= 3.0, got
        assert got["obs_noise"].var == pytest.approx(got["sigma"] ** 2), got


@pytest.mark.parametrize("k", [80.0, 1500.0, 15000.0])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_fitted_contact_recovers_sign_side_and_stiffness(k, sign):
    rng = np.random.default_rng(int(k))
    u = np.zeros((4000, 3))
    u[:, 1] = 0.02 * np.sin(np.linspace(0, 12, 4000))             # axis 1, wall at 0.01 on the + side
    f = np.zeros_like(u)
    f[:, 1] = -k * np.maximum(u[:, 1] - 0.01, 0) * sign
    y = f + rng.normal(0, 0.05, f.shape)
    got = fit_contact(y, u)
    assert got["contact"] and got["sign"] == sign
    assert got["side"][1] == 1.0 and got["side"][0] == got["side"][2] == 0.0
    k_hat = math.sqrt(got["k_min"] * got["k_max"])
    assert k_hat == pytest.approx(k, rel=0.3), got


@pytest.mark.parametrize("side", [1.0, -1.0])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_contact_force_that_falls_as_the_input_goes_deeper_is_no_hinge(sign, side):
    """The slope of force against u gives the sign convention only when it agrees with the force's
    level and side: a force whose magnitude falls with the penetration (presses read through a lagging
    arm) says nothing about the convention, and the fit finds no hinge rather than the other sign; the
    same stream with the magnitude growing is a hinge of that sign."""
    rng = np.random.default_rng(7)
    u = np.zeros((4000, 3))
    u[:, 0] = side * 0.02 * np.sin(np.linspace(0, 12, 4000))       # wall at 0.01 on the side given
    pen = np.maximum(side * u[:, 0] - 0.01, 0.0)
    inside = pen > 0
    for grows, want in ((False, None), (True, sign)):
        f = np.zeros_like(u)
        mag = 300.0 * pen if grows else np.where(inside, 4.0 - 300.0 * pen, 0.0)   # 4 N falling to 1 N
        f[:, 0] = -side * sign * mag
        got = fit_contact(f + rng.normal(0, 0.05, f.shape), u)
        if want is None:
            assert not got["contact"], got
        else:
            assert got["contact"] and got["sign"] == want and got["side"][0] == side, got


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_rls_hinge_recovers_an_exact_hinge_in_either_convention(sign):
    """Noise-free but for a tiny dither: after a few contacts the baseline predicts the hinge exactly."""
    rng = np.random.default_rng(3)
    p = make("rls", model="contact", dim=1)
    k, wall = 900.0, 0.01
    for i in range(3000):
        u = 0.02 * math.sin(i / 200)
        f = -sign * k * max(u - wall, 0.0) + 1e-3 * rng.standard_normal()
        p.observe(i * 1e-3, [f], [u])
    for u in (0.0, 0.012, 0.018):
        assert p.predict(3.1, [u])[0] == pytest.approx(-sign * k * max(u - wall, 0.0), abs=0.02)


def test_the_input_aware_baseline_stands_beside_the_pf():
    """On the contact family, both input-aware predictors are scored on the same streams."""
    from predict.rls import HingeRLS
    rls = []
    for seed in CONTACT_SEEDS:
        s = contact_stream(seed)
        learned = s.info["first_contact_s"] + 1.0
        rls.append(score(HingeRLS(3), s, warmup=learned) / score(make("hold", dim=3), s, warmup=learned))
    print("contact RLS hinge / hold:", np.round(rls, 2))
    assert np.median(rls) < 0.2                  # measured: median 0.045, max 0.06 (an exact hinge: its model)


def _fed(p, s, upto=None):
    order = np.argsort(s.arrival, kind="stable")[:upto]
    for r in order:
        p.observe(s.t[r], s.y[r], arrival=s.arrival[r])
    return order


def test_a_background_fit_is_adopted_with_the_samples_that_came_meanwhile():
    """calibrate='background' (the live processes): fits made, decided on and rebuilt in the fitting
    process, adopted at a later sample; this process never runs one nor decides on one."""
    import threading
    import time
    from predict import fit, selfcal
    s = motion_stream(2001, duration=6.0)
    inline = make("kf", model="motion", dim=3, calibrate=True)
    _fed(inline, s)
    threads, orig, orig_decide = set(), fit.fit_dynamics, selfcal.SelfCalibrating._decide

    def spy(*a, **k):
        threads.add(threading.current_thread().name)
        return orig(*a, **k)

    def decide_spy(*a, **k):
        threads.add("decided: " + threading.current_thread().name)
        return orig_decide(*a, **k)
    fit.fit_dynamics = spy
    selfcal.SelfCalibrating._decide = decide_spy
    selfcal._FITS.clear()                   # inline made these very fits: the cache would answer
    try:
        bg = make("kf", model="motion", dim=3, calibrate="background")
        order = _fed(bg, s)

        def settle():                    # wait for the running fit (a busy machine runs few), adopt it
            deadline = time.monotonic() + 60
            while bg.pending and time.monotonic() < deadline:
                time.sleep(0.01)
                bg._poll()
        settle()
        bg._refit()                      # one more, on all the samples, as the next due refit would
        settle()
    finally:
        fit.fit_dynamics = orig
        selfcal.SelfCalibrating._decide = orig_decide
    assert bg.refits_applied >= 1 and not bg.pending
    assert not threads and not selfcal._FITTING.failed, threads      # made in the fitting process
    assert bg.inner.last_sample_time == s.t[order].max()                # nothing lost in the swap
    # a model as good as inline's at the stream's delays (its fits land at other samples: other numbers)
    cost = {name: fit.dynamics_cost(s.t, s.y, s.arrival, p.params["q"], p.params["tau_v"], p.params["sigma"])
            for name, p in (("background", bg), ("inline", inline))}
    assert cost["background"] < 1.25 * cost["inline"], (cost, bg.params, inline.params)


def test_the_fitting_process_fits_as_this_process_would():
    """FitProcess answers each model's fit with this process's numbers, raises what a fit raised there,
    and serves the next request after it."""
    from predict.selfcal import FitProcess, _fit_samples
    m, c = motion_stream(2003, duration=4.0), contact_stream(3001)
    requests = [("motion", m.t, m.y, m.arrival, None), ("force", c.t, c.y, c.arrival, None),
                ("contact", c.t, c.y, c.arrival, c.u(c.t))]
    fp = FitProcess()
    fp.start()
    try:
        for request in requests:
            here, there = _fit_samples(*request), fp.call(_fit_samples, *request)
            assert here is not None and set(there) == set(here), request[0]
            for k, v in here.items():
                np.testing.assert_allclose(np.asarray(there[k], float), np.asarray(v, float), rtol=1e-12,
                                           err_msg=f"{request[0]} {k}")
        with pytest.raises(TypeError):
            fp.call(_fit_samples, "contact", c.t, c.y, c.arrival, object())     # a TypeError there, as here
        assert fp.call(_fit_samples, *requests[0]).keys() == _fit_samples(*requests[0]).keys()
    finally:
        fp._child.stdin.close()
        fp._child.wait(30)
    assert fp._child.returncode == 0                   # its stdin closed: it ended by itself


def test_a_failed_fitting_process_leaves_the_fits_to_this_one(monkeypatch, caplog):
    """The fitting process killed: the fit is made here, said once, and no process is tried again."""
    from predict import selfcal
    fp = selfcal.FitProcess()
    fp.start()
    fp._child.kill()
    fp._child.wait(30)
    monkeypatch.setattr(selfcal, "_FITTING", fp)
    m = motion_stream(2003, duration=4.0)
    request = ("motion", m.t, m.y, m.arrival, None)
    with caplog.at_level("WARNING", logger="predict.selfcal"):
        got = selfcal._elsewhere(selfcal._fit_samples, *request)
        assert selfcal._elsewhere(selfcal._fit_samples, *request) == got
    assert got == selfcal._fit_samples(*request) and fp.failed
    assert sum("fitting process failed" in r.message for r in caplog.records) == 1


def test_the_fitting_process_ends_with_its_parent_and_needs_no_main_guard(tmp_path):
    """A user's script with no ``if __name__ == "__main__"`` calibrates in the background (a
    multiprocessing worker would re-run it), and the fitting process ends when the script is killed."""
    import os
    import subprocess
    import sys
    import time
    script = tmp_path / "user.py"
    script.write_text(
        "import os, signal, sys\n"
        "from predict import make\n"
        "from predict.families import motion_stream\n"
        "from predict.selfcal import _FITTING, wait_for_fitting\n"
        "s = motion_stream(2004, duration=6.0)\n"
        "p = make('kf', model='motion', dim=3, calibrate='background')\n"
        "wait_for_fitting()\n"
        "for t, y, a in zip(s.t, s.y, s.arrival):\n"
        "    p.observe(t, y, arrival=a)\n"
        "for _ in range(2):                  # the fit running, then one of all the samples\n"
        "    while p.pending:\n"
        "        p._poll()\n"
        "    p._refit()\n"
        "print(p.fits, _FITTING._child.pid, flush=True)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n")
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert run.returncode == -9, run.stderr
    fits, child = map(int, run.stdout.split())
    assert fits >= 1
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and _alive(child):
        time.sleep(0.05)
    assert not _alive(child)


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie that nobody reaps has ended)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_contact_fit_does_not_wait_for_a_running_force_fit():
    """Each model's background fits have their own thread: a bank's slow force fits must not hold the
    contact PF's back (on one shared thread they landed 1.5-3 s late live)."""
    import threading
    from predict.selfcal import _refit_thread
    started, gate = threading.Event(), threading.Event()

    def slow_force_fit():
        started.set()
        return gate.wait(30)
    force = _refit_thread("force").submit(slow_force_fit)
    assert started.wait(30)
    assert _refit_thread("contact").submit(lambda: "contact fit").result(timeout=30) == "contact fit"
    assert not force.done()
    gate.set()
    assert force.result(timeout=30)


def test_the_filters_of_one_stream_share_each_fit():
    """pf, kf and ekf fed the same samples (a PredictorBank) fit as often as one of them alone, and agree."""
    from predict import fit, selfcal
    s = motion_stream(2002, duration=4.0)
    calls, orig = [], fit.fit_dynamics

    def run(kinds):
        selfcal._FITS.clear()
        calls.clear()
        ps = [make(kind, model="motion", dim=3, calibrate=True) for kind in kinds]
        for r in np.argsort(s.arrival, kind="stable"):
            for p in ps:
                p.observe(s.t[r], s.y[r], arrival=s.arrival[r])
        return ps, len(calls)
    fit.fit_dynamics = lambda *a, **k: calls.append(1) or orig(*a, **k)
    try:
        (alone,), n_alone = run(("kf",))
        ps, n_three = run(("pf", "kf", "ekf"))
    finally:
        fit.fit_dynamics = orig
    assert n_three == n_alone >= alone.fits > 0
    assert ps[0].params == ps[1].params == ps[2].params == alone.params


def test_a_flat_or_exact_contact_force_fits_to_finite_numbers():
    """A force stuck at one value beyond the noise (a saturated sensor), and an exact hinge with no
    noise at all: no division by a zero variance, every fitted number finite."""
    import warnings
    u = np.zeros((500, 3))
    u[:, 0] = np.linspace(0.0, 0.02, 500)
    exact = np.zeros_like(u)
    exact[:, 0] = -300.0 * np.maximum(u[:, 0] - 0.01, 0.0)
    flat = np.zeros_like(u)
    flat[250:, 0] = -5.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for y in (exact, flat, exact + flat):
            got = fit_contact(y, u, sigma=0.05)
            assert all(np.all(np.isfinite(np.asarray(v, dtype=float))) for k, v in got.items()
                       if k not in ("side",)), got


def test_the_family_harness_takes_a_stream_length_and_refuses_a_bad_one(capsys, monkeypatch):
    """`python -m predict families --duration S` scores streams of that length (the docs' 8 s figures);
    a length that leaves nothing to score after the warm-up is a usage error, exit 2."""
    from predict import families
    ends, drawn = [], families.motion_stream

    def recorded(*args, **kwargs):
        stream = drawn(*args, **kwargs)
        ends.append(stream.t[-1])
        return stream
    monkeypatch.setattr(families, "motion_stream", recorded)
    assert families.main(["--kind", "motion", "--seeds", "2000", "2000", "--duration", "4"]) == 0
    assert len(ends) == 1 and 3.9 < ends[0] < 4.0, ends
    out = capsys.readouterr().out
    assert "seed 2000: PF" in out and "over 1 seeds" in out
    for bad in ("0", "0.005", "-1", "nan", "abc"):
        with pytest.raises(SystemExit) as exc:
            families.main(["--duration", bad])
        assert exc.value.code == 2
        assert "need a duration of at least 2 s" in capsys.readouterr().err


def _scene_start(s) -> dict:
    """A contact start that describes stream ``s``'s scene as the calibrated defaults describe lee2010's:
    its contact axis (side learned), a stiffness range around its wall, a cap above its peak, its noise
    as the likelihood width, lee2010's input lead."""
    side = [0.0, 0.0, 0.0]
    side[s.info["axis"]] = math.nan
    k = s.info["stiffness"]
    return {**defaults.CONTACT, "side": tuple(side), "k_min": k / 2, "k_max": k * 2,
            "f_max": 1.5 * s.info["peak_n"], "sigma": 1.1 * s.info["sigma"]}


@pytest.mark.parametrize("contradiction", [None, "sign", "stiffness", "axis", "width"])
def test_a_contact_start_stands_while_the_stream_agrees_with_it(contradiction):
    """A start that describes the scene (as the live master's calibrated defaults describe lee2010's)
    stands through every fit while the stream agrees with it; a stream that contradicts it -- the
    other sign convention, a wall 10x stiffer, contact on another axis, a force that is an exact
    hinge where the start expects a lagging arm's misfit -- has the first contact fit replace it,
    and with it the start's input lead, which no fit provides."""
    seed, k = 3002, contact_stream(3002).info["stiffness"]    # the same draws in every variant below
    s = contact_stream(seed, stiffness=k, sign=1.0)
    start = _scene_start(s)
    if contradiction == "sign":
        s = contact_stream(seed, stiffness=k, sign=-1.0)
    elif contradiction == "stiffness":
        s = contact_stream(seed, stiffness=10 * k, sign=1.0)
    elif contradiction == "axis":
        start["side"] = start["side"][1:] + start["side"][:1]
    elif contradiction == "width":
        start["sigma"] = 4 * s.info["sigma"]
    p = make("pf", model="contact", dim=3, seed=seed, calibrate=True, start=start)
    score(p, s, warmup=s.info["first_contact_s"] + 1.0)
    assert p.contact_seen and p.fits >= 3, (p.fits, p.contact_seen)
    if contradiction is None:
        assert p.params == {} and p.refits_applied == 0, p.params
        assert p.inner.model.lag == start["lag"]
    else:
        assert p.refits_applied >= 1 and p.sign == s.info["sign"], (p.params, p.sign)
        assert p.params["side"][s.info["axis"]] == s.info["side"]
        assert p.inner.model.lag == 0.0                 # the start's lead went with its scene


def test_a_non_finite_sample_never_reaches_what_a_fit_reads():
    """observe() of a NaN or inf value (or time) on a calibrating predictor: refused and counted as the
    filters do, and the fits are those of the stream without it (kept, it made every fit's cost NaN)."""
    s = motion_stream(2005, duration=4.0)
    clean, dirty = (make("kf", model="motion", dim=3, calibrate=True) for _ in range(2))
    _fed(clean, s)
    for i, r in enumerate(np.argsort(s.arrival, kind="stable")):
        if i % 97 == 5:
            assert not dirty.observe(s.t[r] + 1e-4, np.array([np.nan, 0.0, np.inf]), arrival=s.arrival[r])
            assert not dirty.observe(math.inf, s.y[r], arrival=s.arrival[r])
        dirty.observe(s.t[r], s.y[r], arrival=s.arrival[r])
    assert dirty.diagnostics()["nonfinite"] == 2 * len(range(5, s.t.size, 97))
    assert clean.fits == dirty.fits > 0 and clean.params == dirty.params
    assert np.all(np.isfinite(dirty.predict(s.t.max() + 0.1)))


def test_a_press_past_the_fitted_cap_calls_for_the_next_fit_at_once():
    """A wall first touched lightly (2 N) gets a cap of CAP_HEADROOM x 2 N from its first fit; when a
    later press goes past it (to 12 N), the next fit comes refit_s / 8 after the last, not refit_s, and
    lifts the cap above the press (without: the PF's force stays capped for up to refit_s)."""
    k, sigma, dt = 2000.0, 0.05, 1e-3
    t = np.arange(0.0, 4.0, dt)
    peak = np.where(t < 2.0, 2.0, 12.0)
    u = np.zeros((t.size, 3))                 # one press per 2 s from 2 mm clear of the wall (at u = 0)
    u[:, 0] = (peak / k + 0.002) * np.sin(np.pi * (t % 2.0) / 2.0) ** 2 - 0.002
    force = np.zeros_like(u)
    force[:, 0] = -k * np.maximum(u[:, 0], 0.0)
    y = force + np.random.default_rng(5).normal(0, sigma, u.shape)
    p = make("pf", model="contact", dim=3, seed=5, calibrate=True)
    fits_at = []
    for i in range(t.size):
        before = p.fits
        p.observe(t[i], y[i], u[i], arrival=t[i] + 0.05)
        if p.fits > before:
            fits_at.append(t[i])
        if t[i] < 2.0:
            cap = p.in_use()["f_max"]
    assert p.contact_seen and cap < 12.0 - 3 * sigma, cap            # the light press's fit capped below 12 N
    past = t[np.argmax((t >= 2.0) & (np.abs(force[:, 0]) > cap + 3 * sigma))]
    later = [f for f in fits_at if f >= 2.0]
    assert later and later[0] <= past + p.refit_s / 8 + dt, (past, fits_at)
    assert p.in_use()["f_max"] >= 12.0 - 3 * sigma


def test_one_noise_spike_far_from_the_wall_does_not_set_the_contact_line():
    """A 4,000 N/m wall pressed 0.5 mm deep, and in free space, 2 cm from it, a few noise spikes past
    the in-contact threshold: the fit's line is the wall's (Theil-Sen first, then least squares on the
    samples near it); a least-squares first line through the far spikes had slope ~0 and a misfit of
    newtons (contact family seed 9037: 0.63 x hold-last)."""
    rng = np.random.default_rng(3)
    n = 4000
    u = np.zeros((n, 3))
    u[:, 0] = np.where(np.arange(n) % 1000 < 500, -0.02, 5e-4 * np.sin(np.linspace(0, 40 * np.pi, n)) ** 2)
    f = np.zeros_like(u)
    f[:, 0] = -4000.0 * np.maximum(u[:, 0], 0.0)
    y = f + rng.normal(0, 0.05, f.shape)
    y[[100, 1100, 2100, 3100], 0] = -0.25                  # 5 sds, pushing the wall's way, 2 cm clear of it
    got = fit_contact(y, u)
    assert got["contact"] and got["side"][0] == 1.0, got
    assert got["stiffness"] == pytest.approx(4000.0, rel=0.2) and got["sigma"] <= 0.08, got
