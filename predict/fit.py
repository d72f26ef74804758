"""Causal model fitting: learn a predictor's parameters from the samples that have arrived.

Motion (and the signal-only force model's dynamics): a prediction-error method at
the stream's own delays. For a candidate (r = q/σ², τ_v) a Kalman filter of the
model (integrated Ornstein-Uhlenbeck velocity, σ = 1) runs over the samples in
arrival order; each sample's value is then predicted from the samples that had
arrived by its own sample time — exactly what the predictor is asked to do
live, at the horizons this network gives — and the squared errors are summed.
Because the sample's noise is independent of that prediction, minimising the
error against noisy samples minimises it against the truth (plus σ², a
constant). The candidate that predicts best is chosen on a wide log grid, then
refined (Nelder-Mead, scipy.optimize); σ² is then the maximum-likelihood scale
of the chosen filter's innovations, and q = r σ². A hold-like candidate (tiny
τ_v, large r) is on the grid, so a stream with little to predict gets a
predictor that does little harm. This is the prediction-error method of system
identification (Ljung, *System Identification*, 2nd ed., 1999, ch. 7), with
the k-step predictor of the stream's delays.

Contact: the force's sign convention (the force *on* the tip, "a wall pushes",
or the force *by* the tip), the contact axes, the stiffness and the force cap,
from the samples in contact: the slope of force against the known input u.

Everything here takes arrays and returns parameter dicts; nothing reads a clock.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy import optimize, stats

from .metrics import diff_noise_sd

#: log10 grids of r = q / sigma^2 (1/s^3) and tau_v (s); inf = constant velocity
R_GRID = np.arange(-2.0, 13.0, 1.0)
TAU_GRID = (1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, math.inf)
MIN_SAMPLES = 20
#: a stream is "excited" when its samples' spread (5th to 95th percentile) exceeds this many noise sds
#: on some axis. One that is not (at rest, a tremor, noise that swamps a small movement) fits a
#: model that the first movement may break: its fit stands only if it predicts 5 % better than
#: holding the last sample, and is marked ``excited: False`` so the self-calibration refits soon
MIN_EXCITATION = 8.0
#: the contact PF's stiffness prior spans the fitted stiffness divided and multiplied by this
STIFFNESS_SPREAD = 2.0
#: a force sample is "in contact" beyond this many noise sds (4: about one Gaussian false alarm per
#: 5,000 samples on three axes, and a fit needs 20 of them)
CONTACT_SDS = 4.0
#: a contact axis's line must explain this fraction of its in-contact force variance (a level with
#: noise explains none; a hinge seen through a lagging arm about a third)
MIN_R2 = 0.2
#: a second contact axis (a corner) must explain this share of the main axis's force
MIN_SHARE = 0.25
#: the fitted contact model's scales, in units of the knee: the penetration sigma / k at which the
#: force reaches the noise (tuned on the contact family's seeds 1000-1014: predict/families.py)
KNEE_WIDTH = 0.5           # the hinge's softplus width eps, in knees (3 knees smears a stiff wall)
WALK_C = 1.0               # the contact location's random walk q_c, in knees^2 per second
WALK_B = 1.0               # a level's random walk q_b, in noise variances per second
#: the robust first line of a contact axis reads this many of its in-contact samples (1 ms)
ROBUST_POINTS = 150
#: with no plateau seen, the force cap is this many times the peak seen (harder presses may come)
CAP_HEADROOM = 3.0
#: the misfit's autocorrelation widens the likelihood by at most sqrt((1 + 0.6) / (1 - 0.6)) = 2 (chosen
#: on lee2010's calibration seeds 0-5 closed loop and 100-105 open: 0.95 gave 0.509 and 0.616 of
#: hold-last, 0.8 0.491 and 0.611, 0.6 0.479 and 0.602; the families' misfit is white)
MAX_MISFIT_RHO = 0.6
#: the noise law: a skewness of the sensor noise (relative to the fitted sigma) counts when its third
#: cumulant stands this many standard errors from zero and the skewness is at least SKEW_MIN; the
#: fitted Gamma law's shape 4 / skewness^2 is kept within SHAPE_RANGE
SKEW_SDS = 4.0
SKEW_MIN = 0.2
SHAPE_RANGE = (1.0, 100.0)
#: the fitted Gamma law's defensive mixture (GammaNoise.outliers): the law's support is bounded, and a
#: model that errs must not leave every particle impossible
GAMMA_OUTLIERS = 0.01


def ou_transition(dt: np.ndarray, q: float, tau: float):
    """(g, e, q00, q01, q11) of the integrated-OU velocity model over gaps ``dt`` (arrays): the mean
    p' = p + g v, v' = e v and the process covariance (as predict.models.MotionModel._mats)."""
    dt = np.asarray(dt, dtype=float)
    if math.isinf(tau) or tau <= 0:
        return dt, np.ones_like(dt), q * dt ** 3 / 3, q * dt ** 2 / 2, q * dt
    e1, e2 = -np.expm1(-dt / tau), -np.expm1(-2 * dt / tau)
    small = dt / tau < 1e-4                                  # CV (the same to 1e-4)
    q11 = np.where(small, q * dt, q * tau * e2 / 2)
    q01 = np.where(small, q * dt ** 2 / 2, q * tau * tau * (e1 - e2 / 2))
    q00 = np.where(small, q * dt ** 3 / 3, q * tau * tau * (dt - 2 * tau * e1 + tau * e2 / 2))
    return tau * e1, np.exp(-dt / tau), q00, q01, q11


@njit(cache=True, nogil=True)           # nogil: an inline fit on another thread leaves the GIL free
def _kf_run(y, g, e, q00, q01, q11, x_out):
    """Kalman filter (H = [1 0], R = 1) per axis over samples y (N, D) with per-gap transitions;
    x_out (N, D, 2) gets the filtered state after each sample. Returns (sum of nu^2/S, count)."""
    n, d = y.shape
    s_norm, cnt = 0.0, 0
    for a in range(d):
        x0, x1 = y[0, a], 0.0
        p00, p01, p11 = 1.0, 0.0, 1e12
        x_out[0, a, 0], x_out[0, a, 1] = x0, x1
        for i in range(1, n):
            gi, ei = g[i], e[i]
            # predict: F P F' + Q with F = [[1, g], [0, e]]
            x0 = x0 + gi * x1
            x1 = ei * x1
            n00 = p00 + 2 * gi * p01 + gi * gi * p11 + q00[i]
            n01 = ei * p01 + gi * ei * p11 + q01[i]
            n11 = ei * ei * p11 + q11[i]
            # update with y (unit noise)
            s = n00 + 1.0
            nu = y[i, a] - x0
            k0, k1 = n00 / s, n01 / s
            x0 += k0 * nu
            x1 += k1 * nu
            p00 = n00 - k0 * n00
            p01 = n01 - k0 * n01
            p11 = n11 - k1 * n01
            if i > 2:                                  # past the diffuse start
                s_norm += nu * nu / s
                cnt += 1
            x_out[i, a, 0], x_out[i, a, 1] = x0, x1
    return s_norm, cnt


class _Stream:
    """The samples of one stream, prepared once per fit: in-order arrivals, and for each sample the
    last in-order sample that had arrived by its own sample time (what a live predictor would have)."""

    def __init__(self, t, y, arrival, axes):
        t, arrival = np.asarray(t, float), np.asarray(arrival, float)
        y = np.asarray(y, float).reshape(len(t), -1)[:, axes]
        order = np.argsort(arrival, kind="stable")
        t, y, arrival = t[order], y[order], arrival[order]
        keep = t > np.maximum.accumulate(np.concatenate([[-np.inf], t[:-1]]))   # drop late ones, as filters do
        self.t, self.y, self.arrival = t[keep], y[keep], arrival[keep]
        self.dt = np.diff(self.t, prepend=self.t[0])
        # for target k (a sample, by sample time): the last processed sample arrived by then
        idx = np.searchsorted(self.arrival, self.t, side="right") - 1
        self.target = np.nonzero(idx >= 2)[0]
        self.base = idx[self.target]
        self.horizon = self.t[self.target] - self.t[self.base]
        self.scale = float(np.std(np.diff(self.y, axis=0))) or 1.0

    def independent(self) -> float:
        """About how many independent prediction errors the targets hold: predictions over overlapping
        horizons share their errors, so one per horizon-long stretch of samples."""
        if self.target.size < 2:
            return float(self.target.size)
        spacing = float(np.median(np.diff(self.t)))
        horizon = float(np.median(self.horizon))
        return self.target.size / max(1.0, horizon / spacing) if spacing > 0 else float(self.target.size)

    def cost(self, log_r: float, tau: float) -> tuple[float, float]:
        """(mean squared prediction error at the stream's delays, ML sigma^2) for r = 10^log_r."""
        r = 10.0 ** log_r
        g, e, q00, q01, q11 = ou_transition(self.dt, r, tau)
        x = np.empty(self.y.shape + (2,))
        s_norm, cnt = _kf_run(self.y / self.scale, g, e, q00, q01, q11, x)
        gh, _, _, _, _ = ou_transition(self.horizon, 1.0, tau)
        xb = x[self.base]
        pred = xb[..., 0] + gh[:, None] * xb[..., 1]
        err = pred - self.y[self.target] / self.scale
        mse = float(np.mean(err ** 2)) if err.size else math.inf
        return mse, (s_norm / cnt if cnt else 1.0) * self.scale ** 2


#: what a fit's dict says about the fit itself, not a parameter of the model: no parameter file holds them
SELECTION_KEYS = ("cost", "contact", "excited", "independent", "axis", "stiffness", "peak", "noise", "in_contact")


def fit_dynamics(t, y, arrival, axes=None) -> dict:
    """{'q', 'tau_v', 'sigma', 'prediction_rmse'} of the motion model from arrived samples (shared over
    ``axes``, default the first three: position in one unit), with the selection's 'cost', 'excited'
    and 'independent' (_Stream.independent). ValueError with fewer than MIN_SAMPLES."""
    y = np.asarray(y, float).reshape(len(t), -1)
    axes = list(range(min(3, y.shape[1]))) if axes is None else list(axes)
    s = _Stream(t, y, arrival, axes)
    if s.target.size < MIN_SAMPLES:
        raise ValueError(f"{s.target.size} usable samples; fitting needs at least {MIN_SAMPLES}")
    noise = diff_noise_sd(np.abs(np.diff(s.y, axis=0)))
    spread = np.percentile(s.y, 95, axis=0) - np.percentile(s.y, 5, axis=0)
    excited = bool(np.any(spread > MIN_EXCITATION * np.maximum(noise, 1e-300)))
    best = (math.inf, None, None)
    for tau in TAU_GRID:
        for lr in R_GRID:
            c, _ = s.cost(lr, tau)
            if c < best[0]:
                best = (c, lr, tau)
    _, lr0, tau0 = best
    if math.isinf(tau0):
        res = optimize.minimize_scalar(lambda lr: s.cost(lr, math.inf)[0], bounds=(lr0 - 1, lr0 + 1),
                                       method="bounded", options={"xatol": 0.05})
        lr, tau = float(res.x), math.inf
    else:
        # the refinement stays within a decade of the grids (a flat cost lets Nelder-Mead wander off)
        lr_lo, lr_hi = R_GRID[0] - 1, R_GRID[-1] + 1
        lt_lo, lt_hi = math.log10(TAU_GRID[0]) - 1, math.log10(max(t for t in TAU_GRID if math.isfinite(t))) + 1

        def inside(z):
            return float(np.clip(z[0], lr_lo, lr_hi)), 10.0 ** float(np.clip(z[1], lt_lo, lt_hi))
        res = optimize.minimize(lambda z: s.cost(*inside(z))[0], [lr0, math.log10(tau0)],
                                method="Nelder-Mead", options={"xatol": 0.05, "fatol": 1e-4 * best[0],
                                                               "maxiter": 60})
        lr, tau = inside(res.x)
    mse, sigma2 = s.cost(lr, tau)
    if mse > best[0]:                                  # the refinement wandered: keep the grid's best
        lr, tau = lr0, tau0
        mse, sigma2 = s.cost(lr, tau)
    if not excited and mse * s.scale ** 2 >= 0.95 * float(np.mean((s.y[s.target] - s.y[s.base]) ** 2)):
        raise ValueError("the fitted dynamics predict no better than holding the last sample")
    sigma = math.sqrt(max(sigma2, 1e-300))
    out = {"q": 10.0 ** lr * sigma2, "tau_v": None if math.isinf(tau) else tau, "sigma": sigma,
           "prediction_rmse": math.sqrt(mse) * s.scale, "cost": mse * s.scale ** 2, "excited": excited,
           "independent": s.independent()}
    law = noise_law(s.t, s.y, sigma)
    if law is not None:
        out["obs_noise"] = law
    return out


def noise_law(t, y, sigma: float):
    """The sensor noise's law where the samples show it skewed: a centred GammaNoise of variance sigma^2
    and the measured skewness (with GAMMA_OUTLIERS), else None (Gaussian).

    The third cumulant comes from second differences of consecutive, equally spaced samples,
    d = e[k+1] - 2 e[k] + e[k-1] + (the signal's, symmetric or small): k3(d) = (1 - 8 + 1) k3(e) = -6 k3(e).
    The signal only dilutes it, so a movement read as noise (a tremor, the fit's misfit) lowers the
    skewness relative to sigma, as it should: the filter sees that noise too. A left-skewed noise stays
    Gaussian (the Gamma law is right-skewed)."""
    t, y = np.asarray(t, float), np.asarray(y, float).reshape(len(t), -1)
    if len(t) < 3 or not sigma > 0:
        return None
    h1, h2 = np.diff(t)[:-1], np.diff(t)[1:]
    even = np.abs(h1 - h2) <= 1e-6 * np.maximum(h1, h2)
    d = (y[2:] - 2 * y[1:-1] + y[:-2])[even]
    if d.shape[0] < 5 * MIN_SAMPLES:
        return None
    d = d - d.mean(axis=0)
    m2 = float(np.mean(d ** 2))
    k3 = float(np.mean(d ** 3))
    if not m2 > 0 or -k3 < SKEW_SDS * math.sqrt(6 * m2 ** 3 / d.size):
        return None
    skew = -k3 / 6 / sigma ** 3
    if skew < SKEW_MIN:
        return None
    from .models import GammaNoise
    shape = float(np.clip(4 / skew ** 2, *SHAPE_RANGE))
    return GammaNoise(shape, sigma / math.sqrt(shape), outliers=GAMMA_OUTLIERS)


def fit_force(t, y, arrival) -> dict:
    """The signal-only force model: its dynamics (as fit_dynamics, over all axes) and, per axis, the
    side the force lies on (-1 negative, +1 positive, 0 both), read from the samples well above noise."""
    y = np.asarray(y, float).reshape(len(t), -1)
    out = fit_dynamics(t, y, arrival, axes=range(y.shape[1]))
    out["side"] = tuple(float(v) for v in force_sides(y, out["sigma"]))
    return out


def force_sides(y, sigma: float) -> np.ndarray:
    """Per axis: -1 or +1 if nearly all samples beyond 4 sigma lie on that side, else 0."""
    y = np.asarray(y, float).reshape(len(y), -1)
    sides = np.zeros(y.shape[1])
    for a in range(y.shape[1]):
        big = y[np.abs(y[:, a]) > 4 * sigma, a]
        if big.size >= 10:
            frac = np.mean(big > 0)
            sides[a] = 1.0 if frac > 0.9 else -1.0 if frac < 0.1 else 0.0
    return sides


def fit_contact(y, u, sigma: float | None = None) -> dict:
    """The contact model's scene from samples of force y (N, D) and input u (N, D): the sensor's sign
    convention, the contact axes, the stiffness range and the force cap.

    ``sign`` is +1 when the force is the one on the tip (it opposes penetration: force falls as u
    moves into the contact, df/du < 0) and -1 for a force by the tip; an axis is a contact axis when
    its force is well above noise and follows u; the stiffness is |df/du| there. The main axis, its
    stiffness, peak force and number of in-contact samples and the sensor's noise come too
    (SELECTION_KEYS): a start that describes a scene is checked against them, and the next fit is
    called for early when new samples contradict them (predict/selfcal.py).
    """
    y, u = np.asarray(y, float), np.asarray(u, float)
    y, u = y.reshape(len(y), -1), u.reshape(len(u), -1)
    if sigma is None:
        sigma = diff_noise_sd(np.abs(np.diff(y, axis=0)), pooled=True) or 1e-3
    side, slopes, caps, explained, misfits, peaks, counts = [], [], [], [], [], [], []
    for a in range(y.shape[1]):
        on = np.abs(y[:, a]) > CONTACT_SDS * sigma
        if on.sum() < 20 or np.ptp(u[on, a]) <= 0:
            side.append(0.0)
            continue
        coef = _robust_line(u[on, a], y[on, a])
        # a robust line first, then, where some samples lie far off it, the least-squares line of the
        # rest: one noise spike beyond the threshold in free space, centimetres from a stiff wall whose
        # contacts span a millimetre of u, sets a least-squares slope by itself, and with it a misfit
        # wide enough to keep itself an inlier
        resid = y[on, a] - np.polyval(coef, u[on, a])
        inlier = np.abs(resid) <= 4 * max(sigma, 1.4826 * float(np.median(np.abs(resid))))
        if inlier.sum() >= 20 and not inlier.all():
            on[np.flatnonzero(on)[~inlier]] = False
            coef = np.polyfit(u[on, a], y[on, a], 1)
            resid = y[on, a] - np.polyval(coef, u[on, a])
        k = coef[0]
        if not np.var(y[on, a]) > 0 or 1.0 - np.var(resid) / np.var(y[on, a]) < MIN_R2:
            side.append(0.0)                             # the force does not follow u: a level, not a hinge
            continue
        # the obstacle's side: contact happens where u is larger (+1) or smaller (-1) than in free space
        off = ~on
        s = math.nan if not off.any() else 1.0 if np.median(u[on, a]) > np.median(u[off, a]) else -1.0
        if off.any() and np.sign(k) != np.sign(np.median(y[on, a]) - np.median(y[off, a])) * s:
            # a hinge's force grows with the penetration: its slope has the sign of its level (from free
            # space's) times its side, whichever the sign convention. One that falls as the input goes
            # deeper is no hinge of u (live lee2010, seed 0, one demo: a fit of sign -1 on side +1, where
            # the force on the tip is negative, replaced the start and the PF was 1.32x hold-last)
            side.append(0.0)
            continue
        side.append(s)
        slopes.append(k)
        explained.append(on.sum() * (np.var(y[on, a]) - np.var(resid)))
        misfits.append(_effective_misfit(resid, np.flatnonzero(on)))
        caps.append(force_cap(y[on, a], u[on, a], sigma))
        peaks.append(float(np.max(np.abs(y[on, a]))))
        counts.append(int(on.sum()))
    if not slopes:                                       # free space so far: nothing known of any wall
        return {"sign": 1.0, "sigma": sigma, "contact": False}
    main = int(np.argmax(explained))                    # the axis whose hinge explains the most force
    hinges = [a for a in range(len(side)) if side[a] != 0.0]
    for i, a in enumerate(hinges):                      # a second hinge must explain a good share too
        if explained[i] < MIN_SHARE * explained[main]:
            side[a] = 0.0
    k_main = slopes[main]
    stiff = abs(k_main)
    knee = sigma / stiff                      # the penetration at which the force reaches the noise
    # the PF's likelihood width: the sensor's noise, or the hinge's misfit where the force is no exact
    # hinge of u (an arm that lags its command, impact ringing), whichever is larger
    return {"sign": -1.0 if k_main > 0 else 1.0, "side": tuple(side), "sigma": max(sigma, misfits[main]),
            "contact": True, "axis": hinges[main], "stiffness": stiff, "peak": peaks[main], "noise": sigma,
            "in_contact": counts[main],
            "k_min": stiff / STIFFNESS_SPREAD, "k_max": stiff * STIFFNESS_SPREAD, "f_max": caps[main],
            "eps": KNEE_WIDTH * knee, "q_c": WALK_C * knee ** 2, "q_b": WALK_B * sigma ** 2}


def _robust_line(x, y) -> np.ndarray:
    """(slope, intercept) of the Theil-Sen line (scipy.stats.theilslopes: the median of pairwise slopes,
    29 % breakdown) of at most ROBUST_POINTS samples spread evenly over the given ones."""
    pick = np.linspace(0, x.size - 1, min(x.size, ROBUST_POINTS)).astype(int)
    slope, intercept, _, _ = stats.theilslopes(y[pick], x[pick])
    return np.array([slope, intercept])


def _effective_misfit(resid, rows) -> float:
    """The hinge's misfit as a likelihood width: its sd, widened by sqrt((1 + rho) / (1 - rho)) for the
    lag-1 autocorrelation rho of the residuals of consecutive samples (an AR(1)'s variance inflation:
    correlated misfit carries fewer independent samples than it has rows). rho is clipped to
    [0, MAX_MISFIT_RHO]: at most a factor 2."""
    nxt = np.flatnonzero(np.diff(rows) == 1)
    if nxt.size < 10 or not (np.std(resid[nxt]) > 0 and np.std(resid[nxt + 1]) > 0):
        return float(np.std(resid))
    rho = float(np.clip(np.corrcoef(resid[nxt], resid[nxt + 1])[0, 1], 0.0, MAX_MISFIT_RHO))
    return float(np.std(resid)) * math.sqrt((1 + rho) / (1 - rho))


def force_cap(f, u, sigma: float) -> float:
    """The force cap of a contact axis from its in-contact samples f (against input u): the level of a
    plateau when the force saturates (the top samples, within 3 noise sds of the peak, cover a spread of
    u that the line would turn into more than 6 sds of force), else CAP_HEADROOM x the peak seen (no
    saturation yet: harder presses may come)."""
    peak = float(np.max(np.abs(f)))
    top = np.abs(f) > peak - 3 * sigma
    if top.sum() >= 20:
        slope = abs(np.polyfit(u, f, 1)[0])
        if slope * np.ptp(u[top]) > 6 * sigma:
            return float(np.median(np.abs(f[top])))
    return CAP_HEADROOM * peak


def dynamics_cost(t, y, arrival, q: float, tau_v: float | None, sigma: float, axes=None) -> float:
    """The mean squared prediction error at the stream's own delays (as fit_dynamics minimises) of
    given parameters: what a fit must beat before it replaces them."""
    y = np.asarray(y, float).reshape(len(t), -1)
    axes = list(range(min(3, y.shape[1]))) if axes is None else list(axes)
    s = _Stream(t, y, arrival, axes)
    if s.target.size < MIN_SAMPLES:
        raise ValueError(f"{s.target.size} usable samples; need at least {MIN_SAMPLES}")
    return s.cost(math.log10(q / sigma ** 2), math.inf if tau_v is None else tau_v)[0] * s.scale ** 2
