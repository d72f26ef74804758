"""Physical constraints of the contact model, on generated data: a wall pushes, never pulls;
a learned side commits once and never flips on release transients; bounded stiffness; friction."""
import math

import numpy as np

import predict
from predict.models import GammaNoise


def _presses(seed=0, T=3.0, bounce=0.0):
    """u goes in and out of a wall at 0.335 (300 N/m); on each release the sensor shows a
    positive 'bounce' transient of `bounce` N for 30 ms (what a pulling hypothesis would fit)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, T, 1e-3)
    u = 0.32 + 0.03 * np.sin(2 * np.pi * 0.7 * t)
    f = -300 * np.maximum(u - 0.335, 0)
    rel = np.flatnonzero((f[:-1] < 0) & (f[1:] == 0))
    y = f + GammaNoise(2, 1 / 3).sample(rng, t.size)
    for r in rel:
        y[r:r + 30] += bounce
    return t, u, f, y


def _run(p, t, u, y, delay=60):
    out = np.full(t.size, np.nan)
    for i in range(t.size):
        j = i - delay
        if j >= 0:
            p.observe(t[j], [y[j]], [u[j]])
            out[i] = p.predict(t[i], [u[i]])[0]
    return out


def test_contact_never_pulls_after_commit_and_side_does_not_flip():
    for seed in range(2):
        t, u, f, y = _presses(seed, bounce=2.5)
        p = predict.make("pf", model="contact", seed=seed, k_max=2000.0)
        out = np.full(t.size, np.nan)
        committed_at = None
        for i in range(t.size):
            j = i - 60
            if j >= 0:
                p.observe(t[j], [y[j]], [u[j]])
                out[i] = p.predict(t[i], [u[i]])[0]
                side = p.diagnostics()["sides"][0]
                if committed_at is None and not math.isnan(side):
                    committed_at, first = i, side
                elif committed_at is not None:
                    assert side == first          # no flip, ever (release bounces included)
        assert committed_at is not None and first == 1.0
        assert np.all(out[committed_at:] <= 1e-12), out[committed_at:].max()
        assert np.all(p.X[:, 0, 0] == 1.0)


def test_contact_onset_bounded_by_stiffness_prior():
    """With k <= k_max and f <= f_max, the onset prediction cannot run away."""
    t, u, f, y = _presses(3)
    out = _run(predict.make("pf", model="contact", seed=1, k_max=600.0, f_max=10.0), t, u, y)
    ok = np.isfinite(out)
    assert out[ok].min() >= -10.0 - 1e-9
    hold = _run(predict.make("hold"), t, u, y)
    e = lambda a: math.sqrt(np.mean((a[ok][500:] - f[ok][500:]) ** 2))
    assert e(out) < 0.5 * e(hold), (e(out), e(hold))


def test_the_stiffness_walk_stays_within_its_prior():
    """A 300 N/m wall seen with a prior of 400-2,000 N/m: the data pull log k down, but a hinge's
    stiffness walks only within [k_min, k_max], reflected at the ends, after every sample, on the fused
    and the model-method paths alike, also where levels become hinges by side flips (free to leave it,
    the walk let lee2010's PF settle on a 25 N/m line through a wall it had placed 6 cm off)."""
    t, u, f, y = _presses(4)
    lo, hi = 400.0 * (1 - 1e-9), 2000.0 * (1 + 1e-9)
    for fused in (True, False):
        for flip_rate in (0.0, 2.0):
            p = predict.make("pf", model="contact", seed=2, k_min=400.0, k_max=2000.0, q_logk=1.0,
                             flip_rate=flip_rate)
            p._use_fast = fused
            lowest = math.inf
            for i in range(60, t.size):
                p.observe(t[i - 60], [y[i - 60]], [u[i - 60]])
                hinge = p.X[..., 0] != 0
                if hinge.any():
                    k = np.exp(p.X[..., 2][hinge])
                    assert lo <= k.min() and k.max() <= hi, (fused, flip_rate, t[i - 60], k.min(), k.max())
                    lowest = min(lowest, k.min())
            assert lowest < 450.0, lowest            # the data did pull k to the bound: not vacuous


def test_contact_friction_axis_follows_sliding_direction():
    """2-D: wall on x (learned), friction -mu |f_x| tanh(v_y / v_slip) on y (mu = 0.3, learned), on 8
    seeds of the filter. On every seed the y prediction follows the sliding direction and beats holding
    the last sample; where the filter learns mu (2-3 of 8: before the wall axis commits its level b
    absorbs the friction, and a mu near 0 with b following each reversal then explains the data almost
    as well, docs/predict.md) it is within 0.7 of hold-last's error."""
    learned = 0
    for seed in range(8):
        rng = np.random.default_rng(5)
        t = np.arange(0, 3, 1e-3)
        ux = np.full(t.size, 0.345)                     # pressing: f_x = -3 N
        uy = 0.02 * np.sin(2 * np.pi * 0.8 * t)
        fx = -300 * (ux - 0.335)
        vy = np.gradient(uy, t)
        fy = -0.3 * np.abs(fx) * np.tanh(vy / 0.005)
        noise = GammaNoise(2, 1 / 3)
        Y = np.column_stack([fx, fy]) + noise.sample(rng, (t.size, 2))
        U = np.column_stack([ux, uy])
        p = predict.make("pf", model="contact", dim=2, side=(np.nan, 0), seed=seed, k_max=600.0, q_b=0.01)
        P = np.full((t.size, 2), np.nan)
        for i in range(t.size):
            if i >= 60:
                p.observe(t[i - 60], Y[i - 60], U[i - 60])
                P[i] = p.predict(t[i], U[i])
        sl = slice(1500, None)
        e_fr = math.sqrt(np.mean((P[sl, 1] - fy[sl]) ** 2))
        e_hold = math.sqrt(np.mean((Y[np.arange(t.size)[sl] - 60, 1] - fy[sl]) ** 2))
        assert np.corrcoef(P[sl, 1], fy[sl])[0, 1] > 0.7 and e_fr < 0.95 * e_hold, (seed, e_fr, e_hold)
        mu = float(np.sum(p.w[:, 1] * np.abs(p.X[:, 1, 2])))
        if abs(mu - 0.3) < 0.05:
            learned += 1
            assert e_fr < 0.7 * e_hold, (seed, e_fr, e_hold)
    assert learned >= 2, learned


def _stiff_wall_with_spikes(seed, spike_every=150):
    """A 10,000 N/m wall at u = 0 (obstacle on the + side): one press to 5 N, then 2.5 s in free space
    sweeping from 3 mm clear up to 0.2 mm clear and back, the sensor's noise (0.05 N) with single
    -0.3 N spikes (6 sds, pushing the wall's way) every ``spike_every`` samples in free space."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, 3.0, 1e-3)
    press = t < 0.5
    u = np.where(press, 5e-4 * np.sin(np.pi * t / 0.5) ** 2 - 1e-4,
                 -1.6e-3 - 1.4e-3 * np.cos(2 * np.pi * (t - 0.5) / 1.25))
    f = -1e4 * np.maximum(u, 0.0)
    y = f + rng.normal(0, 0.05, t.size)
    spikes = np.flatnonzero(~press)[::spike_every]
    y[spikes] -= 0.3
    return t, u, f, y


def test_a_noise_spike_in_free_space_plants_no_wall():
    """Sensor resetting waits for rescue_n consecutive unexplained samples: a single spike, which no
    wall hypothesis explains, is noise, and planting a wall where the probe stands (c = u - |y| / k)
    made the PF predict newtons when the probe swept back through that place, clear of the real
    wall. The press, which the particles' prior did not explain, is still rescued and tracked."""
    t, u, f, y = _stiff_wall_with_spikes(7)
    clear = (t > 0.8) & (u < -1e-4)
    pressed = (t > 0.35) & (t < 0.5)                     # the press's second half, seen 0.1 s late
    err, rescues = {}, {}
    for n in (1, 3):
        p = predict.make("pf", model="contact", seed=3, side=(1.0,), k_min=5e3, k_max=2e4, f_max=20.0,
                         sigma=0.05, eps=2e-6, q_c=1e-11, rescue_n=n)
        out = _run(p, t, u, y, delay=100)
        err[n] = [math.sqrt(np.mean((out[m] - f[m]) ** 2)) for m in (clear, pressed)]
        rescues[n] = p.rescues
    assert err[3][0] <= 0.1, err                 # within 2 sds of the noise wherever the probe is clear
    assert err[1][0] >= 3 * err[3][0] + 0.1, err  # what a rescue on each spike did (the test can fail)
    assert rescues[3] > 0 and err[3][1] <= 0.5, (err, rescues)   # 0.5 N of a 5 N press


def test_in_a_contact_the_particles_hold_an_unexplained_sample_is_rescued_at_once():
    """Pressing a known wall (side fixed) whose place jumps by 0.3 mm mid-press: the particles hold a
    contact and none explains the new force, so the first such sample is rescued (the wait is for
    spikes in free space only)."""
    t = np.arange(0, 0.6, 1e-3)
    u = 4e-4 * np.sin(np.pi * t / 0.6) ** 2
    wall = np.where(t < 0.3, 0.0, 3e-4)
    f = -1e4 * np.maximum(u - wall, 0.0)
    y = f + np.random.default_rng(2).normal(0, 0.05, t.size)
    p = predict.make("pf", model="contact", seed=3, side=(1.0,), k_min=5e3, k_max=2e4, f_max=20.0,
                     sigma=0.05, eps=2e-6, q_c=1e-11, rescue_n=3)
    first_bad = None
    for i in range(t.size):
        before = p.rescues
        p.observe(t[i], [y[i]], [u[i]])
        if t[i] >= 0.3 and first_bad is None and p.model._bad[0]:
            first_bad = (t[i], p.rescues - before)
    assert first_bad is not None and first_bad[1] == 1, first_bad
