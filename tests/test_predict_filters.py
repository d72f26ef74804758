"""Predictor protocol, PF correctness (log weights, resamplers, KLD) and quality against exact solutions."""
import math

import numpy as np
import pytest

import predict
from predict import resample
from predict.models import GammaNoise


@pytest.mark.parametrize("kind", predict.FILTERS)
def test_protocol_ordering_and_counters(kind):
    if kind == "rls":                     # the contact baseline: the same protocol, with the input u
        inner = predict.make(kind, model="contact", dim=2)
        p = type("WithInput", (), {"observe": lambda s, t, y: inner.observe(t, y, [0.0, 0.0]),
                                   "predict": lambda s, t: inner.predict(t, [0.0, 0.0]),
                                   "last_sample_time": property(lambda s: inner.last_sample_time),
                                   "diagnostics": lambda s: inner.diagnostics(), "reset": lambda s: inner.reset()})()
    else:
        p = predict.make(kind, model="motion", dim=2, seed=0)
    assert p.last_sample_time is None and np.isnan(p.predict(1.0)).all()
    assert p.observe(0.00, [0.1, 0.2]) and p.observe(0.02, [0.1, 0.2])
    assert not p.observe(0.01, [9.0, 9.0])          # older: ignored, must not corrupt
    assert not p.observe(0.02, [9.0, 9.0])          # duplicate
    assert not p.observe(0.03, [np.nan, 0.0])
    d = p.diagnostics()
    assert (d["observed"], d["out_of_order"], d["duplicates"], d["nonfinite"]) == (2, 1, 1, 1)
    assert {"n_particles", "ess", "resamples"} <= d.keys()
    assert p.last_sample_time == 0.02
    y = p.predict(0.05)
    assert y.shape == (2,) and np.all(np.abs(y - [0.1, 0.2]) < 0.01)
    with pytest.raises(ValueError, match="dim=2"):
        p.observe(0.04, [1.0, 2.0, 3.0])
    p.reset()
    assert p.last_sample_time is None and p.diagnostics()["observed"] == 0


@pytest.mark.parametrize("kind", ["pf", "kf", "ekf"])
def test_predict_does_not_mutate_state(kind):
    p = predict.make(kind, model="force", side=-1, seed=3)
    rng = np.random.default_rng(0)
    for k in range(50):
        p.observe(k * 1e-3, [-2.0 + 0.1 * rng.standard_normal()])
    a = p.predict(0.2)
    for _ in range(100):
        p.predict(0.1 + rng.random())
    assert np.array_equal(a, p.predict(0.2))
    q = predict.make(kind, model="force", side=-1, seed=3)
    rng = np.random.default_rng(0)
    for k in range(50):
        q.observe(k * 1e-3, [-2.0 + 0.1 * rng.standard_normal()])
    p.observe(0.05, [-2.0]); q.observe(0.05, [-2.0])
    assert np.array_equal(p.predict(0.2), q.predict(0.2))          # same seed, same answers


def test_log_weights_survive_a_60_sigma_outlier():
    p = predict.make("pf", model="motion", sigma=1e-3, seed=0)
    for k in range(20):
        p.observe(k * 0.02, 0.0)
    p.observe(0.4, 0.06)                                  # 60 sigma
    assert np.isfinite(p.predict(0.45)).all() and np.isfinite(p.w).all()
    assert p.w.sum() == pytest.approx(1.0)


@pytest.mark.parametrize("name", sorted(resample.RESAMPLERS))
def test_resamplers_are_unbiased(name):
    """Mean copies of each particle over many draws = N w (the residual one included)."""
    rng = np.random.default_rng(5)
    w = rng.dirichlet(np.full(10, 0.7))
    W = np.stack([w, w[::-1]], axis=1)
    reps = 4000
    counts = np.zeros((10, 2))
    for _ in range(reps):
        idx = resample.RESAMPLERS[name](rng, W)
        for c in range(2):
            counts[:, c] += np.bincount(idx[:, c], minlength=10)
    mean = counts / reps
    se = np.sqrt(10 * W * (1 - W) / reps) + 1e-3          # multinomial bound (others are tighter)
    assert np.all(np.abs(mean - 10 * W) < 5 * se)


def test_resample_only_when_ess_low_and_kld_adapts():
    p = predict.make("pf", model="motion", sigma=0.05, q=1e-4, seed=0)    # broad likelihood: ESS stays high
    for k in range(30):
        p.observe(k * 0.02, 0.0)
    assert p.diagnostics()["resamples"] < 5
    kl = predict.make("pf", model="motion", particles="kld", kld_min=30, kld_max=3000, seed=0)
    ns = []
    for k in range(60):
        kl.observe(k * 0.02, 0.001 * math.sin(k / 5))
        ns.append(kl.diagnostics()["n_particles"])
    assert ns[0] == 3000 and 30 <= min(ns) < 1000 and kl.diagnostics()["resamples"] > 0


def _lg_run(kind, n=20_000, steps=60, seed=0, delay=5):
    rng = np.random.default_rng(11)
    m = dict(q=4.0, sigma=2e-3)
    p = predict.make(kind, model="motion", particles=n, seed=seed, **m)
    x, v, est = 0.0, 0.1, []
    dt = 0.02
    for k in range(steps):
        v += rng.normal(0, math.sqrt(4.0 * dt))
        x += v * dt
        p.observe(k * dt, x + rng.normal(0, 2e-3))
        est.append(p.predict(k * dt + delay * 0.001)[0])
    return np.array(est), p


def test_pf_matches_exact_kf_on_linear_gaussian():
    pf, _ = _lg_run("pf")
    kf, k = _lg_run("kf")
    sd = math.sqrt(k.P[0, 0, 0])                              # steady-state posterior sd of position
    err = (pf - kf)[10:] / sd
    assert np.sqrt(np.mean(err ** 2)) < 0.1                    # MC error of N=20k is ~0.02 sd
    hold, _ = _lg_run("hold")
    assert np.sqrt(np.mean(((hold - kf)[10:] / sd) ** 2)) > 1.0   # the bound is not vacuous


@pytest.mark.parametrize("law", ["gamma", "gamma_mixed", "gamma_literal"])
def test_the_gamma_proposal_weights_give_the_exact_posterior(law):
    """One step from a known Gaussian cloud: drawn from the Gaussian stand-in and reweighted by the
    Gamma likelihood, the weighted particles' position mean matches the exact posterior mean (prior x
    Gamma likelihood, by quadrature) within 5 Monte Carlo standard errors (from the weights' ESS)."""
    from predict.models import GammaNoise, MotionModel
    theta = 2e-4
    noise = {"gamma": GammaNoise(2.0, theta), "gamma_mixed": GammaNoise(2.0, theta, outliers=0.05),
             "gamma_literal": GammaNoise(1.5, theta, centred=False)}[law]
    m = MotionModel(q=0.5, obs_noise=noise)
    rng = np.random.default_rng(11)
    n, dt, y = 200_000, 0.01, 1.3e-3
    X = np.empty((n, 1, 2))
    X[:, 0, 0] = 1e-3 + 4e-4 * rng.standard_normal(n)
    X[:, 0, 1] = 0.02 + 0.01 * rng.standard_normal(n)
    lw = np.zeros((n, 1))
    out = m.propose(rng, X, dt, [y], lw)
    w = np.exp(lw[:, 0] - lw[:, 0].max())
    w /= w.sum()
    est = float(np.sum(w * out[:, 0, 0]))
    sd = math.sqrt(float(np.sum(w * (out[:, 0, 0] - est) ** 2)))
    se = sd * math.sqrt(float(np.sum(w * w)))
    # exact: the predicted position is Gaussian (mean, var over dt), times the likelihood in x
    mean = 1e-3 + 0.02 * dt
    var = 4e-4 ** 2 + 0.01 ** 2 * dt ** 2 + 0.5 * dt ** 3 / 3
    grid = np.linspace(mean - 10 * math.sqrt(var), mean + 10 * math.sqrt(var), 400_001)
    dens = np.exp(-0.5 * (grid - mean) ** 2 / var + noise.logpdf(y - grid))
    exact = float(np.sum(grid * dens) / np.sum(dens))
    assert abs(est - exact) < 5 * se, (est, exact, se)
    assert abs(est - exact) < 0.05 * math.sqrt(var)          # and the estimate is useful, not just noisy


def test_fused_kernel_equals_generic_path():
    """The numba-fused observe and the model-method path give identical numbers (1-D, same draws)."""
    a = predict.make("pf", model="force", side=-1, seed=4)
    b = predict.make("pf", model="force", side=-1, seed=4)
    b._use_fast = False
    rng = np.random.default_rng(1)
    for k in range(200):
        y = [-max(0.0, math.sin(k / 30)) * 3 + 0.3 * rng.standard_normal()]
        a.observe(k * 1e-3, y); b.observe(k * 1e-3, y)
    assert np.allclose(a.predict(0.25), b.predict(0.25), rtol=1e-9, atol=1e-12)
    assert a.diagnostics()["resamples"] == b.diagnostics()["resamples"] > 0
    # the motion model's optimal proposal and moment-matched resampling, 3-D
    a = predict.make("pf", model="motion", dim=3, q=1.0, sigma=1e-4, seed=4)
    b = predict.make("pf", model="motion", dim=3, q=1.0, sigma=1e-4, seed=4)
    b._use_fast = False
    for k in range(300):
        y = [0.02 * math.sin(k / 40), 0.01 * math.cos(k / 25), 1e-4 * rng.standard_normal()]
        a.observe(k * 1e-2, y); b.observe(k * 1e-2, y)
    assert a.model.optimal_proposal
    assert np.allclose(a.predict(3.1), b.predict(3.1), rtol=1e-9, atol=1e-12)
    assert a.diagnostics()["resamples"] == b.diagnostics()["resamples"] > 0
    # ... and its Gamma-law counterpart (the stand-in's draw, reweighted)
    from predict.models import GammaNoise
    law = GammaNoise(2.0, 1e-4, outliers=0.01)
    a = predict.make("pf", model="motion", dim=3, q=1.0, obs_noise=law, seed=4)
    b = predict.make("pf", model="motion", dim=3, q=1.0, obs_noise=law, seed=4)
    b._use_fast = False
    for k in range(300):
        y = [0.02 * math.sin(k / 40), 0.01 * math.cos(k / 25), 0.0] + law.sample(rng, 3)
        a.observe(k * 1e-2, y); b.observe(k * 1e-2, y)
    assert np.allclose(a.predict(3.1), b.predict(3.1), rtol=1e-9, atol=1e-12)
    assert a.diagnostics()["resamples"] == b.diagnostics()["resamples"] > 0
    e1 = predict.make("ekf", model="force", side=-1, dim=2)
    e2 = predict.make("ekf", model="force", side=-1, dim=2)._fast_off()
    for k in range(200):
        y = [-max(0.0, math.sin(k / 30)) * 3, math.cos(k / 20)]
        e1.observe(k * 1e-3, y); e2.observe(k * 1e-3, y)
    assert np.allclose(e1.predict(0.3), e2.predict(0.3), rtol=1e-9) and np.allclose(e1.P, e2.P, rtol=1e-8)


def _contact_stream(seed=3, delay=100):
    rng = np.random.default_rng(seed)
    t = np.arange(0, 4, 1e-3)
    u = 0.315 + 0.035 * np.sin(2 * np.pi * 0.8 * t) + 0.005 * np.sin(2 * np.pi * 2.3 * t)
    f = -300 * np.maximum(u - 0.335, 0)
    return t, u, f, f + GammaNoise(2, 1 / 3).sample(rng, t.size), delay


def _run(p, t, y, delay, u=None):
    out = np.empty(t.size)
    for i in range(t.size):
        j = i - delay
        if j >= 0:
            p.observe(t[j], y[j], None if u is None else u[j])
        out[i] = p.predict(t[i], None if u is None else u[i])[0]
    return out


def test_contact_pf_beats_hold_last_by_far():
    """Wall at 0.335 m, 300 N/m, Gamma noise, 100 ms delay: mean RMSE over 3 seeds < hold/3."""
    t, u, f, y, d = _contact_stream()
    hold = _run(predict.make("hold"), t, y, d)
    e_hold = predict.metrics.window(t, hold[:, None], f[:, None], 0.5)["rmse"]
    e_pf = np.mean([predict.metrics.window(t, _run(predict.make("pf", model="contact", seed=s), t, y, d, u)[:, None],
                                           f[:, None], 0.5)["rmse"] for s in range(3)])
    assert e_pf < e_hold / 3, (e_pf, e_hold)


def _pushes(seed, T=2.5):
    rng = np.random.default_rng(seed)
    t = np.arange(0, T, 1e-3)
    f = np.zeros_like(t)
    for c in np.arange(0.3, T, 0.6):
        a, w = rng.uniform(2, 5), rng.uniform(0.12, 0.2)
        f += a * np.clip(np.sin(np.pi * (t - c) / (2 * w)), 0, None) * ((t > c) & (t < c + 2 * w))
    return t, f


def test_pf_beats_ekf_on_skewed_gamma_noise():
    noise = GammaNoise(2.0, 1 / 3)
    wins = []
    for seed in range(3):
        t, f = _pushes(seed)
        y = f + noise.sample(np.random.default_rng(100 + seed), t.size)
        e = {k: predict.metrics.window(t, _run(predict.make(k, model="force", obs_noise=noise, seed=seed),
                                               t, y, 20)[:, None], f[:, None], 0.3)["rmse"] for k in ("pf", "ekf")}
        wins.append((e["pf"], e["ekf"]))
    # Against the fair EKF (smoothed hinge + state floor, no lock-up) the margin is small: mean PF RMSE
    # 0.40 vs EKF 0.45 N on these seeds (the PF uses the Gamma likelihood, the EKF only its moments).
    pf, ekf = np.mean(wins, axis=0)
    assert pf < ekf, wins


def test_force_ekf_recovers_after_release():
    """Press, 1 s out of contact, press again: the force EKF must not lock up on the inactive side."""
    rng = np.random.default_rng(7)
    t = np.arange(0, 2.0, 1e-3)
    f = np.where((t < 0.3) | ((t > 1.5) & (t < 1.9)), -3.0, 0.0)
    y = f + GammaNoise(2.0, 1 / 3).sample(rng, t.size)
    for params in ({}, {"q": 1e6, "tau_v": 0.003}):
        p = predict.make("ekf", model="force", side=-1, seed=0, **params)
        out = _run(p, t, y, 0)
        press = (t > 1.6) & (t < 1.9)
        assert abs(np.mean(out[press]) + 3.0) < 0.5, (params, np.mean(out[press]))
        assert abs(np.mean(out[(t > 0.5) & (t < 1.4)])) < 0.3
    # the unprotected linearisation (sharp hinge, no floor) does lock up: that is what the floor prevents
    p = predict.make("ekf", model="force", side=-1, seed=0, ekf_eps=0.05, ekf_floor=float("inf"))
    out = _run(p, t, y, 0)
    assert abs(np.mean(out[(t > 1.6) & (t < 1.9)])) < 0.5


def test_metrics_errors_and_window():
    e = predict.metrics.errors(np.array([[0.0, 0.0], [3.0, 4.0]]), np.zeros((2, 2)))
    assert e["mse"] == pytest.approx(12.5) and e["rmse"] == pytest.approx(math.sqrt(12.5)) and e["mae"] == 2.5
    w = predict.metrics.window([0.0, 1.0, 2.0], [[1.0], [2.0], [4.0]], [[0.0], [0.0], [0.0]], 0.5, 2.5)
    assert w["mse"] == pytest.approx(10.0) and w["n"] == 2
    with pytest.raises(ValueError, match="shape"):
        predict.metrics.errors(np.zeros(3), np.zeros(4))


def test_contact_fixed_side_axes_and_force_bound():
    """side=(nan, 0, 0): x learns the hinge, y/z are level-only; a hinge never exceeds f_max."""
    p = predict.make("pf", model="contact", dim=3, side=(np.nan, 0, 0), q_b=10.0, seed=0)
    u = np.array([0.30, 0.0, 0.05])
    p.observe(0.0, [0.0, 0.0, 0.0], u)
    assert np.all(p.X[:, 1:, 0] == 0) and set(np.unique(p.X[:, 0, 0])) <= {-1.0, 0.0, 1.0}
    m = predict.models.ContactModel(dim=1, f_max=5.0, eps=1e-6)
    X = np.array([[[1.0, 0.30, math.log(1e4), 0.0]]])
    assert m.output(X, np.array([0.40]))[0, 0] == pytest.approx(-5.0)


def test_contact_fused_kernel_equals_generic_path_3d():
    """3-D contact with a learned hinge axis and two friction axes: the fused observe (input velocity,
    walk, weights, resampling, side commit, rescue check in numba) equals the model-method path."""
    rng = np.random.default_rng(5)
    t = np.arange(0, 1.5, 1e-3)
    u = np.stack([0.315 + 0.035 * np.sin(2 * np.pi * 0.8 * t), 0.02 * np.sin(2 * np.pi * 0.5 * t), 0.05 + 0 * t], 1)
    fx = -300 * np.maximum(u[:, 0] - 0.335, 0)
    f = np.stack([fx, 0.3 * np.abs(fx) * np.tanh(np.gradient(u[:, 1], t) / 0.01), 0 * t], 1)
    y = f + GammaNoise(2, 1 / 3).sample(rng, f.shape)
    kw = dict(model="contact", dim=3, side=(np.nan, 0, 0), q_b=1.0, f_max=10, k_max=600, seed=2)
    a, b = predict.make("pf", **kw), predict.make("pf", **kw)
    b._use_fast = False
    for i in range(t.size):
        a.observe(t[i], y[i].copy(), u[i].copy()); b.observe(t[i], y[i].copy(), u[i].copy())
    da, db = a.diagnostics(), b.diagnostics()
    assert da["rescues"] == db["rescues"] > 0 and da["resamples"] == db["resamples"] > 0
    assert da["sides"] == db["sides"] and da["sides"][0] in (-1.0, 1.0)
    # the particles go through the same arithmetic in both paths: equal bit for bit. The weights
    # do not: numpy's np.exp is SIMD code, the kernel's math.exp libm, which differ by an ulp, and a
    # weight is one exp over the sum of N of them (measured: 1.8e-15 relative at most)
    np.testing.assert_array_equal(a.X, b.X)
    np.testing.assert_allclose(a.w, b.w, rtol=1e-14, atol=0)
    # the fused prediction also predicts the friction term; the hinge axis is the same in both
    assert np.allclose(a.predict(1.6, u[-1])[0], b.predict(1.6, u[-1])[0], rtol=1e-12, atol=1e-12)


def test_kld_count_follows_the_spread_of_the_propagated_candidates():
    """Fox's bound on occupied bins: a widely spread model needs many particles, a tight one few.

    (Counting bins before propagation, or stopping at the first candidate, pins N at kld_min.)"""
    def final_n(q):
        p = predict.make("pf", model="motion", particles="kld", kld_min=20, kld_max=4000, q=q, seed=3)
        rng = np.random.default_rng(5)
        for k in range(80):
            p.observe(k * 0.02, 0.3 + rng.normal(0, 5e-4))
        return p.diagnostics()["n_particles"]
    tight, wide = final_n(1e-4), final_n(10.0)
    assert 20 <= tight < wide
    assert wide > 200


def test_the_optimal_proposal_follows_the_exact_posterior_where_the_prior_degenerates():
    """A linear-Gaussian stream whose noise (0.05 mm) is far below a step's spread (0.6 mm): the exact
    posterior is the KF's. Drawn from p(x' | x, y) with moment-matched draws, the PF's 0.1 s prediction
    stays within 1/sqrt(N) posterior sds of the KF's (RMS): i.i.d. draws alone put each step's mean
    about that far off (the mean of N draws), matched ones do not; drawn from the prior (the paper's
    bootstrap), most particles miss each sample and it wanders further still."""
    rng = np.random.default_rng(5)
    q, sigma, dt, n = 1.0, 5e-5, 0.01, 1500
    x, v = np.zeros(n), 0.0
    for i in range(1, n):
        v += rng.normal(0, math.sqrt(q / dt)) * dt
        x[i] = x[i - 1] + v * dt
    y, t = x + rng.normal(0, sigma, n), np.arange(n) * dt
    kf = predict.make("kf", model="motion", q=q, sigma=sigma)
    pfs = {p: predict.make("pf", model="motion", q=q, sigma=sigma, proposal=p, seed=3) for p in ("optimal", "prior")}
    dev, sd = {p: [] for p in pfs}, []
    for i in range(n):
        kf.observe(t[i], [y[i]])
        for f in pfs.values():
            f.observe(t[i], [y[i]])
        if i > 50:
            k = kf.predict(t[i] + 0.1)[0]
            for p, f in pfs.items():
                dev[p].append(f.predict(t[i] + 0.1)[0] - k)
            P = kf.P[0]
            sd.append(math.sqrt(P[0, 0] + 0.2 * P[0, 1] + 0.01 * P[1, 1]))   # sd of p + 0.1 v
    rel = {p: float(np.sqrt(np.mean(np.square(d)))) / float(np.mean(sd)) for p, d in dev.items()}
    n_particles = pfs["optimal"].diagnostics()["n_particles"]
    # measured: 0.041 and 0.70 (i.i.d. draws: 0.14)
    assert rel["optimal"] < 1 / math.sqrt(n_particles) and rel["prior"] > 2 * rel["optimal"], rel
    assert pfs["optimal"].model.optimal_proposal and not pfs["prior"].model.optimal_proposal


def test_the_optimal_proposal_is_used_only_where_it_is_exact_or_weighted_exact():
    """Gaussian noise: the exact p(x' | x, y); Gamma noise: a Gaussian stand-in, its weights corrected.
    Levy state noise or a hinge output: the PF keeps drawing from the prior."""
    from predict.models import GammaNoise, MotionModel
    assert MotionModel(sigma=1e-3).optimal_proposal
    assert MotionModel(obs_noise=GammaNoise(2.0, 1e-3)).optimal_proposal
    assert not MotionModel(state_noise=GammaNoise(2.0, 1e-4)).optimal_proposal
    assert not predict.make("pf", model="force", dim=3, side=(-1, 0, 0)).model.optimal_proposal
    with pytest.raises(ValueError, match="proposal"):
        MotionModel(proposal="best")


def test_a_filter_pickles_and_goes_on_identically():
    """A PF (its own random stream included) survives pickling: the copy predicts and continues exactly
    as the original (a filter can be handed to another process, or saved with a run)."""
    import pickle
    a = predict.make("pf", model="contact", dim=3, seed=1, side=(float("nan"), 0, 0))
    u = np.array([0.3, 0.0, 0.05])
    for i in range(100):
        a.observe(i * 1e-3, np.array([-0.5 * (i > 50), 0.0, 0.0]), u)
    b = pickle.loads(pickle.dumps(a))
    assert np.array_equal(a.predict(0.2, u), b.predict(0.2, u))
    for p in (a, b):
        p.observe(0.1001, np.array([-0.5, 0.0, 0.0]), u)
    assert np.array_equal(a.predict(0.2, u), b.predict(0.2, u))


@pytest.mark.parametrize("kind", ["pf", "kf"])
def test_a_filter_catching_up_ends_where_one_fed_everything_at_once_is(kind):
    """predict.base.CatchingUp: a rebuilt filter observes a queue a few samples per step, samples that
    arrive meanwhile added, and then holds exactly the state of one that observed them all in a row,
    in as many steps as CATCH_UP_SAMPLES a step (less the one each step brings) take."""
    from predict.base import CATCH_UP_SAMPLES, CatchingUp
    rng = np.random.default_rng(5)
    t = np.arange(400) * 0.02
    y = np.column_stack([np.sin(t), np.cos(0.7 * t)]) + rng.normal(0, 1e-3, (t.size, 2))
    at_once = predict.make(kind, "motion", dim=2, seed=3)
    for ts, yy in zip(t, y):
        at_once.observe(ts, yy)
    rebuilt = CatchingUp(predict.make(kind, "motion", dim=2, seed=3), zip(t[:300], y[:300]))
    steps, arrivals = 0, iter(zip(t[300:], y[300:]))
    while not rebuilt.step():
        steps += 1
        nxt = next(arrivals, None)      # a new sample each step, as a loop's tick brings
        if nxt is not None:
            rebuilt.add(*nxt)
    for nxt in arrivals:
        rebuilt.add(*nxt)
    while not rebuilt.step():
        steps += 1
    backlog, net = 300, CATCH_UP_SAMPLES - 1          # each of the first 100 steps brings one
    expected = math.ceil(backlog / net) if backlog <= 100 * net else \
        100 + math.ceil((backlog + 100 - 100 * CATCH_UP_SAMPLES) / CATCH_UP_SAMPLES)
    assert steps + 1 == expected, (steps, expected)
    assert rebuilt.predictor.last_sample_time == at_once.last_sample_time
    np.testing.assert_array_equal(rebuilt.predictor.predict(t[-1] + 0.1), at_once.predict(t[-1] + 0.1))
