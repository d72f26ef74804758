"""Noise laws and models: moments, closed-form n-step sums, Jacobians against finite differences."""
import math

import numpy as np
import pytest
from scipy import stats

import predict
from predict.models import ContactModel, ForceModel, GammaNoise, GaussianNoise, MotionModel, NoiseStream


def test_gamma_noise_centred_and_literal_moments():
    rng = np.random.default_rng(0)
    c = GammaNoise(2.0, 3.0).sample(rng, 200_000)
    lit = GammaNoise(2.0, 3.0, centred=False).sample(rng, 200_000)
    se = math.sqrt(2 * 9 / 200_000)
    assert abs(c.mean()) < 5 * se and abs(lit.mean() - 6.0) < 5 * se
    assert lit.min() >= 0 and c.min() >= -6.0
    assert abs(c.var() / 18.0 - 1) < 0.03
    assert stats.skew(c) == pytest.approx(2 / math.sqrt(2), rel=0.1)       # skewness 2/sqrt(shape)


def test_gamma_sum_is_gamma_n_shape():
    """sample_sum(n) ~ sum of n draws: KS against Gamma(n*shape, scale) shifted by the centring."""
    g = GammaNoise(2.0, 0.5)
    rng = np.random.default_rng(1)
    s = g.sample_sum(rng, 7, 20_000)
    loop = sum(g.sample(rng, 20_000) for _ in range(7))
    assert stats.ks_2samp(s, loop).pvalue > 0.001
    assert stats.kstest(s + 7 * 1.0, stats.gamma(14.0, scale=0.5).cdf).pvalue > 0.001


def test_logpdf_normalised_and_zero_below_support():
    for law in (GaussianNoise(0.3), GammaNoise(2.0, 0.2), GammaNoise(2.0, 0.2, centred=False),
                GammaNoise(2.0, 0.2, outliers=0.05)):
        x = np.linspace(-5, 10, 300_001)
        assert np.trapezoid(np.exp(law.logpdf(x)), x) == pytest.approx(1.0, abs=1e-4)
    assert GammaNoise(2.0, 1.0).logpdf(-2.5) == -np.inf


@pytest.mark.parametrize("law", [GaussianNoise(0.3), GammaNoise(2.0, 0.2), GammaNoise(1.5, 0.2, centred=False),
                                 GammaNoise(2.0, 0.2, outliers=0.05)])
def test_the_kernels_likelihood_is_the_laws(law):
    """The filters' kernels read a law through its code array: the same log-density, outlier mixture and
    support bound included."""
    from predict._kernels import noise_logpdf
    code = law.code()
    for x in np.linspace(-2.0, 3.0, 101):
        want = float(law.logpdf(x))
        got = noise_logpdf(x, code)
        assert got == want if math.isinf(want) else got == pytest.approx(want, rel=1e-12, abs=1e-12), (x, got, want)


@pytest.mark.parametrize("bad", [dict(shape=0, scale=1), dict(shape=1, scale=-1)])
def test_noise_rejects_bad_parameters(bad):
    with pytest.raises(ValueError, match="must be > 0"):
        GammaNoise(**bad)


@pytest.mark.parametrize("law", [GammaNoise(2.0, 0.33333), GammaNoise(0.5, 2.0, centred=False), GaussianNoise(0.7)])
@pytest.mark.parametrize("block", [1, 7, 1024])
def test_noise_stream_equals_per_call_draws(law, block):
    """Drawn in blocks, the stream gives exactly the values of one law.sample(rng, dim) per call."""
    stream = NoiseStream(law, np.random.default_rng(5), 3, block=block)
    rng = np.random.default_rng(5)
    for _ in range(2500):
        got = stream.next()
        assert got.shape == (3,)
        np.testing.assert_array_equal(got, law.sample(rng, 3))


@pytest.mark.parametrize("bad", [0, -3, 2.5, True, "3", None])
def test_noise_stream_rejects_bad_sizes(bad):
    with pytest.raises(ValueError, match="dim"):
        NoiseStream(GaussianNoise(1.0), np.random.default_rng(0), bad)
    with pytest.raises(ValueError, match="block"):
        NoiseStream(GaussianNoise(1.0), np.random.default_rng(0), 3, block=bad)


@pytest.mark.parametrize("tau_v", [None, 0.003, 0.05])
def test_cv_closed_form_transition_composes(tau_v):
    """One draw over 0.13 s has the mean/cov of 130 draws of 1 ms (the delay-compensation claim);
    also with a damped (integrated Ornstein-Uhlenbeck) velocity, tau_v."""
    m = MotionModel(1, q=2.0, tau_v=tau_v)
    rng = np.random.default_rng(2)
    X0 = np.tile([[[0.1, 0.5]]], (40_000, 1, 1))
    one = m.sample(rng, X0, 0.13)[:, 0, :]
    F, Q, _, _ = m._mats(0.13)
    assert np.allclose(one.mean(0), F @ [0.1, 0.5], atol=4 * np.sqrt(np.diag(Q) / 40_000))
    assert np.allclose(np.cov(one.T), Q, rtol=0.04)
    # Q(dt) from composition: F(h)^n and the sum of F^i Q(h) F^iT equal the closed forms
    h, n = 1e-3, 130
    Fh, Qh = m._mats(h)[:2]
    acc = np.zeros((2, 2))
    for _ in range(n):
        acc = Fh @ acc @ Fh.T + Qh
    Fn, Qn = m._mats(n * h)[:2]
    assert np.allclose(np.linalg.matrix_power(Fh, n), Fn) and np.allclose(acc, Qn, rtol=1e-8)


def test_gamma_state_noise_adds_n_step_variance():
    m = MotionModel(1, q=1e-9, state_noise=GammaNoise(2.0, 1e-3), step=0.02)
    rng = np.random.default_rng(3)
    x = m.sample(rng, np.zeros((50_000, 1, 2)), 0.2)[:, 0, 0]       # 10 steps
    assert x.var() == pytest.approx(10 * 2 * 1e-6, rel=0.04)
    assert stats.skew(x) == pytest.approx(2 / math.sqrt(20), rel=0.2)


def _fd(f, x, h=1e-6):
    """d f(x)[a, ...] / d x[a, j] by central differences, per axis a."""
    cols = []
    for j in range(x.shape[-1]):
        e = np.zeros_like(x)
        e[:, j] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("side", [1, -1, 0])
def test_force_model_jacobians_match_finite_differences(side):
    m = ForceModel(dim=3, side=side, eps=0.05)
    x = np.array([[0.03, 1.0], [-0.02, -2.0], [0.5, 3.0]])
    assert np.allclose(m.jac_h(x), _fd(m.output, x), atol=1e-6)
    assert np.allclose(m.jac_f(x, 0.01), _fd(lambda z: m.mean(z, 0.01), x), atol=1e-8)


def test_force_model_is_one_sided_and_nonlinear():
    m = ForceModel(dim=1, side=-1, eps=0.05)
    s = np.array([[[-3.0, 0]], [[0.0, 0]], [[3.0, 0]]])
    f = m.output(s)[:, 0]
    assert f[0] == pytest.approx(0, abs=1e-12) and f[2] == pytest.approx(-3.0, abs=1e-9) and f[1] < 0
    assert abs(m.jac_h(s[0])[0, 0]) < 1e-20 and m.jac_h(s[2])[0, 0] == pytest.approx(-1.0)


def test_contact_model_hinge_per_axis():
    m = ContactModel(dim=1, eps=1e-6)
    X = np.array([[[1.0, 0.335, math.log(300.0), 0.1]], [[-1.0, 0.2, math.log(100.0), 0.0]],
                  [[0.0, 0.3, 0.0, 0.25]]])
    f = m.output(X, np.array([0.345]))[:, 0]
    assert f == pytest.approx([-300 * 0.01, 0.0, 0.25], abs=1e-6)     # a hinge has no offset: it cannot pull
    with pytest.raises(ValueError, match="needs u"):
        m.output(X)


@pytest.mark.parametrize("lag", [0.02, -0.015])
def test_contact_model_input_lag_either_way(lag):
    """u_eff = u - lag v: a tip that lags its command (lag > 0) or leads it (lag < 0, an impedance
    controller's damping on the command's velocity); v is the input's 10 ms EMA velocity, which a
    constant-velocity input reaches exactly."""
    m = ContactModel(dim=1, eps=1e-6, side=(1,), friction=False, lag=lag)
    v, dt = 0.1, 1e-3
    m.reset()
    for k in range(200):
        m._observe_input(np.array([0.3 + v * k * dt]), dt if k else 0.0)
    u = 0.3 + v * 199 * dt
    X = np.array([[[1.0, 0.3, math.log(300.0), 0.0]]])
    assert m.output(X, np.array([u]))[0, 0] == pytest.approx(-300 * (u - lag * v - 0.3), rel=1e-9)
    with pytest.raises(ValueError, match="finite lag"):
        ContactModel(dim=1, lag=math.nan)


def test_make_model_errors_are_actionable():
    with pytest.raises(ValueError, match="unknown model"):
        predict.make("pf", model="nope")
    with pytest.raises(ValueError, match="unknown parameter wobble for model 'motion'; valid: q, sigma"):
        predict.make("pf", model="motion", wobble=3)
    with pytest.raises(ValueError, match="use 'pf'"):
        predict.make("ekf", model="contact")
