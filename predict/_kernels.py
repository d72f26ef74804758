"""numba kernels: the built-in models' equations, then the filters' fused steps built on them.

The model classes (predict/models/) call the equation kernels, so each equation has one
implementation; the filters' fast paths (predict/fast.py) call the fused steps, which run a whole
PF/EKF observe or predict in one compiled call (at N=200 a numpy PF step is call overhead, ~17 calls).
Both halves stay in this one file on purpose: numba's cache is invalidated per source file, and a
cached kernel is not recompiled when a kernel it calls changes in another file.
Random numbers come from the filter's own FastRNG stream (_rng.py: seeded from its numpy Generator);
the fused kernels draw from its state directly, the model methods through rng.standard_normal/random,
in the same order, so both paths give equal numbers.
Noise laws are passed as a code array (kind, a, b, offset, log-normaliser, the outlier Gaussian's
log-weight minus its log-normaliser, its sd, its mean): kind -1 none, 0 Gaussian (a = sd), 1 Gamma (a = shape, b = scale; optionally mixed with a
Gaussian, GammaNoise.outliers).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._rng import fill_normal, fill_uniform

NEG_INF = -math.inf


@njit(cache=True, inline="always")
def softplus(z):
    if z > 35.0:
        return z
    if z < -35.0:
        return math.exp(z)
    return math.log1p(math.exp(z))


@njit(cache=True, inline="always")
def logistic(z):
    return 0.5 * (1.0 + math.tanh(0.5 * z))


@njit(cache=True, inline="always")
def noise_logpdf(x, nz):
    if nz[0] == 0.0:
        r = x / nz[1]
        return -0.5 * r * r - nz[4]
    z = x + nz[3]
    lp = (nz[1] - 1.0) * math.log(z) - z / nz[2] - nz[4] if z > 0.0 else NEG_INF
    if nz[5] == NEG_INF:
        return lp
    r = (x - nz[7]) / nz[6]                    # the outlier mixture's Gaussian (nz[5]: its normalised log-weight)
    lg = nz[5] - 0.5 * r * r
    if lp < lg:
        lp, lg = lg, lp
    return lp + math.log1p(math.exp(lg - lp))


@njit(cache=True, inline="always")
def hinge(s, sgn, hg, eps):
    if hg == 0.0:
        return sgn * s
    return sgn * eps * softplus(s / eps)


@njit(cache=True, inline="always")
def hinge_d(s, sgn, hg, eps):
    if hg == 0.0:
        return sgn
    return sgn * logistic(s / eps)


# ================================================================= model equations
# ----------------------------------------------------------------- constant velocity (+ hinge output)
@njit(cache=True)
def cv_sample(X, dt, L, Z, jumps):
    """In place: p += g v + L00 z0 + jump, v = e v + L10 z0 + L11 z1 (closed form for any dt);
    L = [L00, L10, L11, g, e] (constant velocity: g = dt, e = 1).

    Z: >= 2*N*A standard normals; jumps: N*A Levy increments of p, or empty.
    """
    N, A, _ = X.shape
    has_j = jumps.shape[0] > 0
    for i in range(N):
        for a in range(A):
            j = i * A + a
            z0 = Z[2 * j]
            v = X[i, a, 1]
            X[i, a, 0] += L[3] * v + L[0] * z0
            if has_j:
                X[i, a, 0] += jumps[j]
            X[i, a, 1] = L[4] * v + L[1] * z0 + L[2] * Z[2 * j + 1]


#: the largest cloud whose optimal-proposal draws are moment-matched: at 10,000 particles i.i.d. draws
#: leave the mean 1 % of a sd off, and the matching's extra pass cost 16 % of the observe
MATCH_MAX_PARTICLES = 2000


@njit(cache=True)
def pair_whitening(Z, start, step, n, w, a, out):
    """Moment matching (Glasserman 2003, sec. 4.5) of the n pairs (Z[start + k step], Z[start + k step
    + 1]): out = (m0, m1, l00, l10, l11), their mean and the Cholesky factor of their covariance under
    the weights w[:, a] (normalised; an empty w: equal weights), which `whitened` turns into mean 0 and
    covariance I exactly. The noise a cloud is moved by then adds no Monte Carlo error to its mean,
    where N i.i.d. draws leave it about 1/sqrt(ESS) of a sd off. n < 3 or a degenerate draw: the
    identity (the pairs as drawn)."""
    out[0], out[1], out[2], out[3], out[4] = 0.0, 0.0, 1.0, 0.0, 1.0
    if n < 3:
        return
    eq = w.shape[0] == 0
    m0 = m1 = s00 = s01 = s11 = 0.0
    for k in range(n):
        j = start + k * step
        wk = 1.0 / n if eq else w[k, a]
        z0, z1 = Z[j], Z[j + 1]
        m0 += wk * z0
        m1 += wk * z1
        s00 += wk * z0 * z0
        s01 += wk * z0 * z1
        s11 += wk * z1 * z1
    l00, l10, l11 = chol2(s00 - m0 * m0, s01 - m0 * m1, s11 - m1 * m1)
    if l00 > 1e-3 and l11 > 1e-3:
        out[0], out[1], out[2], out[3], out[4] = m0, m1, l00, l10, l11


@njit(cache=True, inline="always")
def whitened(z0, z1, c):
    """The pair (z0, z1) under pair_whitening's coefficients c."""
    u0 = (z0 - c[0]) / c[2]
    return u0, (z1 - c[1] - c[3] * u0) / c[4]


@njit(cache=True)
def cv_optimal(X, y, L, obs, R, Z, lw, w, ess):
    """The locally optimal proposal of a linear-Gaussian step, in place (Doucet, Godsill & Andrieu 2000):
    x' ~ p(x' | x, y) = N(m + K nu, Q - K K' S), lw += log p(y | x) = log N(nu; 0, S), with the prior
    mean m = (p + g v, e v), nu = y - mean(noise) - m_p, S = Q00 + R, K = Q[:, 0] / S; L = [L00, L10, L11,
    g, e] as cv_sample (Q = L L'); Z: 2*N*A standard normals, in cv_sample's order.
    obs: the noise law's code. A Gaussian's R is its variance and the draw is exact; its weights do not
    depend on the draw, so they are normalised first (into w, ess; returns normalise's flag, False: an
    axis with no finite weight, left to the caller) and, up to MATCH_MAX_PARTICLES, the draws are
    moment-matched under them per axis (pair_whitening): the new cloud's weighted mean is then exactly
    the weighted mean transition, its covariance closer to that plus Q - K K' S (the particles' means
    and their draws still correlate at random). For a Gamma law the draw uses a Gaussian of variance R
    as the likelihood's stand-in and the weight is corrected by p(y | x') / N(y; x'_p + mean, R), so the
    importance sampling stays exact for the true law; those weights depend on the draw, which is
    therefore left i.i.d., and lw unnormalised."""
    N, A, _ = X.shape
    q00 = L[0] * L[0]
    q01 = L[1] * L[0]
    q11 = L[1] * L[1] + L[2] * L[2]
    S = q00 + R
    k0, k1 = q00 / S, q01 / S
    c00, c10, c11 = chol2(q00 * R / S, q01 * R / S, q11 - q01 * q01 / S)     # of the posterior's Q - K K' S
    lc = 0.5 * math.log(2.0 * math.pi * S)
    gamma = obs[0] == 1.0
    mean = obs[1] * obs[2] - obs[3] if gamma else 0.0
    lr = 0.5 * math.log(2.0 * math.pi * R)
    for i in range(N):
        for a in range(A):
            m0 = X[i, a, 0] + L[3] * X[i, a, 1]
            nu = y[a] - mean - m0
            lw[i, a] += -0.5 * nu * nu / S - lc
            X[i, a, 0] = m0 + k0 * nu
            X[i, a, 1] = L[4] * X[i, a, 1] + k1 * nu
    wh = np.zeros((A, 5))                  # per axis pair_whitening's coefficients; the identity:
    wh[:, 2] = 1.0
    wh[:, 4] = 1.0
    if not gamma:
        if not normalise(lw, w, ess):
            return False
        if N <= MATCH_MAX_PARTICLES:
            # also at an ESS near 1: the heavy particle's draw goes to 0, its exact mean, and the light
            # ones' large draws keep the weighted covariance I (the refresh then redraws from it)
            for a in range(A):
                pair_whitening(Z, 2 * a, 2 * A, N, w, a, wh[a])
    for i in range(N):
        for a in range(A):
            j = i * A + a
            z0, z1 = whitened(Z[2 * j], Z[2 * j + 1], wh[a])
            X[i, a, 0] += c00 * z0
            X[i, a, 1] += c10 * z0 + c11 * z1
            if gamma:
                r = y[a] - X[i, a, 0]
                d = r - mean
                lw[i, a] += noise_logpdf(r, obs) + 0.5 * d * d / R + lr
    return True


@njit(cache=True)
def cv_loglik(X, y, lw, obs, sgn, hg, eps):
    N, A, _ = X.shape
    for i in range(N):
        for a in range(A):
            lw[i, a] += noise_logpdf(y[a] - hinge(X[i, a, 0], sgn[a], hg[a], eps), obs)


@njit(cache=True)
def cv_output(S, sgn, hg, eps, out):
    """S, out: (M, A) latent signal -> output."""
    M, A = S.shape
    for i in range(M):
        for a in range(A):
            out[i, a] = hinge(S[i, a], sgn[a], hg[a], eps)


@njit(cache=True)
def cv_output_d(S, sgn, hg, eps, out):
    M, A = S.shape
    for i in range(M):
        for a in range(A):
            out[i, a] = hinge_d(S[i, a], sgn[a], hg[a], eps)


# ----------------------------------------------------------------- input-aware contact
# ContactModel's bookkeeping lives in three float arrays, so the fused observe does the per-sample
# work (input velocity, friction term, walk sds, side commit, rescue check) instead of Python:
#   axis state (CS_ROWS, A), rows below: the input's EMA velocity, last u, u_eff, friction term,
#     commit streak, learning (0/1), fixed side, smallest |residual|, friction axis (0/1), unexplained (0/1);
CS_V, CS_ULAST, CS_UEFF, CS_FR, CS_STREAK, CS_LEARN, CS_FIXED, CS_MINRES, CS_FRIC, CS_BAD = range(10)
CS_ROWS = 10
#   stream scalars (SC_SIZE,): an input seen (0/1), |normal force| at the last sample, and the number of
#     unexplained axes the fused observe already found (-1: left to ContactModel.rescue);
SC_HAS_U, SC_FN, SC_NBAD = range(3)
SC_SIZE = 3
#   constants (CP_SIZE,): fixed at construction (commit_n and the normal axis, -1 = none, as floats).
(CP_EPS, CP_FMAX, CP_LAG, CP_VSLIP, CP_FLIP, CP_QC, CP_QLOGK, CP_QB, CP_QMU, CP_SD, CP_MEAN, CP_COMMIT,
 CP_NORMAL, CP_LOGK_LO, CP_LOGK_HI) = range(15)
CP_SIZE = 15


@njit(cache=True, inline="always")
def contact_force(side, c, logk, b, u, eps, fmax, fr):
    """side != 0: a one-sided hinge, f = -side * min(k eps softplus(side (u - c) / eps), fmax): its sign is
    fixed (the obstacle can only push the tip out, never pull).  side == 0: a level b plus Coulomb
    friction, f = b - mu * fr with mu stored in the log-stiffness slot and fr = |f_n| * tanh(v / v_s)."""
    if side == 0.0:
        return b - abs(logk) * fr
    return -side * min(math.exp(logk) * eps * softplus(side * (u - c) / eps), fmax)


@njit(cache=True)
def contact_sample(X, sq, pflip, Z, U, lo, hi, fric):
    """In place: Gaussian random walks (sq: (A, 3) sds per axis; Z: >= 3*N*A normals); side redrawn
    where U < pflip[axis] (U/pflip is uniform given U < pflip, so the same uniform picks the new side).
    log k walks within its prior [lo, hi], reflected at the ends, on every axis but a friction axis
    (fric[a] != 0), whatever the particle's side: a level may become a hinge by a flip or a commit.
    On a friction axis the slot holds mu, whose sign contact_force drops."""
    N, A, _ = X.shape
    for i in range(N):
        for a in range(A):
            j = i * A + a
            X[i, a, 1] += sq[a, 0] * Z[3 * j]
            lk = X[i, a, 2] + sq[a, 1] * Z[3 * j + 1]
            if fric[a] == 0.0:
                lk = reflect(lk, lo, hi)
            X[i, a, 2] = lk
            X[i, a, 3] += sq[a, 2] * Z[3 * j + 2]
            if U[j] < pflip[a]:
                X[i, a, 0] = min(float(int(U[j] / pflip[a] * 3.0)), 2.0) - 1.0


@njit(cache=True, inline="always")
def reflect(x, lo, hi):
    """x folded back into [lo, hi] at its ends (a random walk reflected there)."""
    w = hi - lo
    if w <= 0.0:
        return lo
    r = (x - lo) % (2.0 * w)
    return lo + (r if r <= w else 2.0 * w - r)


@njit(cache=True)
def contact_output(X, u, eps, fmax, fr, out):
    N, A, _ = X.shape
    for i in range(N):
        for a in range(A):
            out[i, a] = contact_force(X[i, a, 0], X[i, a, 1], X[i, a, 2], X[i, a, 3], u[a], eps, fmax, fr[a])


@njit(cache=True)
def contact_loglik(X, y, u, lw, obs, eps, fmax, fr, minres):
    """lw += log p(y | x, u); minres[a] = smallest |residual| on axis a (for rescue)."""
    N, A, _ = X.shape
    for a in range(A):
        minres[a] = math.inf
    for i in range(N):
        for a in range(A):
            r = y[a] - contact_force(X[i, a, 0], X[i, a, 1], X[i, a, 2], X[i, a, 3], u[a], eps, fmax, fr[a])
            lw[i, a] += noise_logpdf(r, obs)
            if abs(r) < minres[a]:
                minres[a] = abs(r)


@njit(cache=True)
def contact_input(axes, scalars, consts, u, dt):
    """The input's 10 ms EMA velocity, u_eff = u - lag v and the friction term (ContactModel._observe_input)."""
    A = u.shape[0]
    has = scalars[SC_HAS_U] != 0.0
    a = min(1.0, dt / 0.01)
    for j in range(A):
        if has and dt > 0:
            axes[CS_V, j] = (1 - a) * axes[CS_V, j] + a * (u[j] - axes[CS_ULAST, j]) / dt
        axes[CS_ULAST, j] = u[j]
        axes[CS_UEFF, j] = u[j] - consts[CP_LAG] * axes[CS_V, j]
        fric = axes[CS_FRIC, j] != 0.0
        axes[CS_FR, j] = scalars[SC_FN] * math.tanh(axes[CS_V, j] / consts[CP_VSLIP]) if fric else 0.0
    scalars[SC_HAS_U] = 1.0


@njit(cache=True)
def contact_walk(axes, consts, dt, sq, pflip):
    """Random-walk sds (A, 3) and side-flip probabilities (A,) over dt (ContactModel._walk)."""
    A = axes.shape[1]
    s0, s1, s2 = math.sqrt(consts[CP_QC] * dt), math.sqrt(consts[CP_QLOGK] * dt), math.sqrt(consts[CP_QB] * dt)
    sm = math.sqrt(consts[CP_QMU] * dt)
    pf = -math.expm1(-consts[CP_FLIP] * dt)
    for a in range(A):
        sq[a, 0] = s0
        sq[a, 1] = sm if axes[CS_FRIC, a] != 0.0 else s1
        sq[a, 2] = s2
        pflip[a] = pf if axes[CS_LEARN, a] != 0.0 else 0.0


@njit(cache=True)
def contact_commit(X, y, axes, scalars, consts):
    """After the weights: |normal force| at this sample, side commit, and the axes no particle explains
    within 3 sd (axes[CS_BAD]); returns their number (ContactModel.rescue's bookkeeping)."""
    N, A, _ = X.shape
    sd, om = consts[CP_SD], consts[CP_MEAN]
    nrm = int(consts[CP_NORMAL])
    if nrm >= 0 and axes[CS_LEARN, nrm] == 0.0:
        scalars[SC_FN] = max(0.0, -axes[CS_FIXED, nrm] * (y[nrm] - om))
    else:
        scalars[SC_FN] = 0.0
    for a in range(A):
        if axes[CS_LEARN, a] == 0.0:
            continue
        ya = y[a] - om
        s = 1.0 if ya > 3 * sd else (-1.0 if ya < -3 * sd else 0.0)
        st = axes[CS_STREAK, a]
        st = st + s if s != 0 and s * st >= 0 else s
        axes[CS_STREAK, a] = st
        if abs(st) >= consts[CP_COMMIT]:
            side = -math.copysign(1.0, st)
            axes[CS_LEARN, a] = 0.0
            axes[CS_FIXED, a] = side
            ue = axes[CS_UEFF, a]
            for i in range(N):
                if X[i, a, 0] != side:
                    X[i, a, 0] = side
                    X[i, a, 1] = ue - side * abs(ya) / math.exp(X[i, a, 2])
                X[i, a, 3] = 0.0
    nbad = 0
    lim = 3.0 * sd
    for a in range(A):
        b = axes[CS_MINRES, a] > lim
        axes[CS_BAD, a] = 1.0 if b else 0.0
        nbad += b
    return nbad


# ================================================================= filter fused steps (predict/fast.py)
# ----------------------------------------------------------------- weights and resampling
@njit(cache=True)
def normalise(lw, w, ess):
    """Log weights -> normalised log and linear weights, ESS per axis; False if an axis has no finite weight."""
    N, A = lw.shape
    for a in range(A):
        m = NEG_INF
        for i in range(N):
            if lw[i, a] > m:
                m = lw[i, a]
        if not (m > NEG_INF) or not math.isfinite(m):
            return False
        s = 0.0
        for i in range(N):
            e = math.exp(lw[i, a] - m)
            w[i, a] = e
            s += e
        ls = m + math.log(s)
        s2 = 0.0
        for i in range(N):
            w[i, a] /= s
            lw[i, a] -= ls
            s2 += w[i, a] * w[i, a]
        ess[a] = 1.0 / s2
    return True


@njit(cache=True)
def systematic_column(u0, w, a, m, idx):
    """idx[:m] = systematic draws (offset u0 in [0,1)) from column a of w (also predict.resample.systematic)."""
    N = w.shape[0]
    tot = 0.0
    for i in range(N):
        tot += w[i, a]
    j = 0
    c = w[0, a] / tot
    for i in range(m):
        t = (u0 + i) / m
        while c < t and j < N - 1:
            j += 1
            c += w[j, a] / tot
        idx[i] = j


@njit(cache=True, inline="always")
def uniform_axis(lw, w, ess, a):
    """Equal weights on axis a (after it was resampled)."""
    N = w.shape[0]
    lu = -math.log(N)
    for i in range(N):
        w[i, a] = 1.0 / N
        lw[i, a] = lu
    ess[a] = N


@njit(cache=True, inline="always")
def chol2(c00, c01, c11):
    """(l00, l10, l11): the Cholesky factor of the 2x2 covariance [[c00, c01], [c01, c11]] (singular ok)."""
    l00 = math.sqrt(max(c00, 0.0))
    l10 = c01 / l00 if l00 > 0.0 else 0.0
    return l00, l10, math.sqrt(max(c11 - l10 * l10, 0.0))


@njit(cache=True)
def resample_low(uoff, X, lw, w, ess, thr, buf, idx):
    """Systematic resampling of the axes whose ESS < thr * N, in place; returns how many.

    uoff: one uniform offset per low axis, in axis order (drawn only when needed).
    """
    N, A, K = X.shape
    count = 0
    for a in range(A):
        if ess[a] >= thr * N:
            continue
        count += 1
        systematic_column(uoff[count - 1], w, a, N, idx)
        for i in range(N):
            for k in range(K):
                buf[i, k] = X[idx[i], a, k]
        for i in range(N):
            for k in range(K):
                X[i, a, k] = buf[i, k]
        uniform_axis(lw, w, ess, a)
    return count


@njit(cache=True)
def n_low(ess, thr, N):
    c = 0
    for a in range(ess.shape[0]):
        if ess[a] < thr * N:
            c += 1
    return c


@njit(cache=True)
def _resample_fused(state, X, lw, w, ess, thr, buf, idx):
    """Offsets from the same stream, in the order the generic path draws them (rng.random(c))."""
    c = n_low(ess, thr, X.shape[0])
    if c > 0 and buf.shape[0] == X.shape[0]:
        uoff = np.empty(c)
        fill_uniform(state, uoff)
        resample_low(uoff, X, lw, w, ess, thr, buf, idx)
    return c


# ----------------------------------------------------------------- PF: constant velocity (+ hinge output)
@njit(cache=True)
def cv_pf_step(state, X, lw, w, ess, dt, y, L, jumps, obs, sgn, hg, eps, thr, buf, idx):
    """One fused observe: sample over dt, weight, normalise, systematic resampling of the axes
    whose ESS < thr*N when buf is non-empty (else the caller resamples); returns their number,
    -1 = degenerate."""
    Z = np.empty(2 * X.shape[0] * X.shape[1])
    fill_normal(state, Z)
    cv_sample(X, dt, L, Z, jumps)
    cv_loglik(X, y, lw, obs, sgn, hg, eps)
    if not normalise(lw, w, ess):
        return -1
    return _resample_fused(state, X, lw, w, ess, thr, buf, idx)


@njit(cache=True)
def gaussian_refresh(X, lw, w, ess, thr, Z):
    """Resampling by moment matching (the Gaussian particle filter, Kotecha & Djuric 2003), in place:
    on each axis whose ESS < thr*N the particles are redrawn from the Gaussian with the weighted
    cloud's mean and covariance (2 states), at equal weights, with moment-matched draws
    (pair_whitening): exactly that mean and covariance, the particles all starting from one point.
    Where the cloud is near Gaussian this keeps its spread, which duplicating a few heavy particles
    loses when a sharp likelihood meets a fast move. Z: 2*N*(number of low axes) standard normals;
    returns that number."""
    N, A, _ = X.shape
    count = 0
    wh = np.empty(5)
    for a in range(A):
        if ess[a] >= thr * N:
            continue
        m0 = m1 = 0.0
        for i in range(N):
            m0 += w[i, a] * X[i, a, 0]
            m1 += w[i, a] * X[i, a, 1]
        c00 = c01 = c11 = 0.0
        for i in range(N):
            d0, d1 = X[i, a, 0] - m0, X[i, a, 1] - m1
            c00 += w[i, a] * d0 * d0
            c01 += w[i, a] * d0 * d1
            c11 += w[i, a] * d1 * d1
        l00, l10, l11 = chol2(c00, c01, c11)
        pair_whitening(Z, 2 * count * N, 2, N, w[:0], a, wh)
        for i in range(N):
            j = 2 * (count * N + i)
            z0, z1 = whitened(Z[j], Z[j + 1], wh)
            X[i, a, 0] = m0 + l00 * z0
            X[i, a, 1] = m1 + l10 * z0 + l11 * z1
        uniform_axis(lw, w, ess, a)
        count += 1
    return count


@njit(cache=True)
def cv_optimal_pf_step(state, X, lw, w, ess, y, L, obs, R, thr, buf, idx):
    """cv_pf_step with the locally optimal proposal (cv_optimal) instead of the prior, and resampling
    by moment matching (gaussian_refresh) when buf is non-empty (else the caller resamples)."""
    Z = np.empty(2 * X.shape[0] * X.shape[1])
    fill_normal(state, Z)
    if not cv_optimal(X, y, L, obs, R, Z, lw, w, ess) or (obs[0] == 1.0 and not normalise(lw, w, ess)):
        return -1
    c = n_low(ess, thr, X.shape[0])
    if c > 0 and buf.shape[0] == X.shape[0]:
        Z2 = np.empty(2 * X.shape[0] * c)
        fill_normal(state, Z2)
        gaussian_refresh(X, lw, w, ess, thr, Z2)
    return c


@njit(cache=True)
def cv_predict(X, w, tau, lmean, sgn, hg, eps, out):
    """tau: the mean transition's gain g(tau) on v (tau itself for constant velocity)."""
    N, A, _ = X.shape
    for a in range(A):
        acc = 0.0
        for i in range(N):
            acc += w[i, a] * hinge(X[i, a, 0] + tau * X[i, a, 1] + lmean, sgn[a], hg[a], eps)
        out[a] = acc


# ----------------------------------------------------------------- PF: contact, the whole observe in one call
@njit(cache=True)
def contact_observe(state, X, lw, w, ess, dt, y, u, axes, scalars, consts, obs, thr, buf, idx):
    """The fused contact observe: input features, walk, sample, weight (minres), normalise, systematic
    resampling of low-ESS axes (when buf is non-empty), then contact_commit.  Returns r as cv_pf_step;
    scalars[SC_NBAD] = the commit's count, or -1 when the commit is left to the caller (it resamples
    first, or r < 0)."""
    N, A, _ = X.shape
    scalars[SC_NBAD] = -1.0
    contact_input(axes, scalars, consts, u, dt)
    sq = np.empty((A, 3))
    pflip = np.empty(A)
    contact_walk(axes, consts, dt, sq, pflip)
    n = N * A
    Z = np.empty(3 * n)
    fill_normal(state, Z)
    U = np.empty(n)
    fill_uniform(state, U)
    contact_sample(X, sq, pflip, Z, U, consts[CP_LOGK_LO], consts[CP_LOGK_HI], axes[CS_FRIC])
    contact_loglik(X, y, axes[CS_UEFF], lw, obs, consts[CP_EPS], consts[CP_FMAX], axes[CS_FR], axes[CS_MINRES])
    if not normalise(lw, w, ess):
        return -1
    r = _resample_fused(state, X, lw, w, ess, thr, buf, idx)
    if r > 0 and buf.shape[0] != N:
        return r
    scalars[SC_NBAD] = contact_commit(X, y, axes, scalars, consts)
    return r


@njit(cache=True)
def contact_predict(X, w, u, tau, axes, scalars, consts, out):
    """Prediction at tau after the last sample: u_eff and velocity from the secant blended with the EMA
    velocity (T = 10 ms), hinge/level outputs, then Coulomb friction with the predicted normal force."""
    N, A, _ = X.shape
    T = 0.01
    has = scalars[SC_HAS_U] != 0.0
    eps, fmax, lag = consts[CP_EPS], consts[CP_FMAX], consts[CP_LAG]
    v = np.empty(A)
    for a in range(A):
        if has:
            v[a] = (u[a] - axes[CS_ULAST, a] + axes[CS_V, a] * T) / (tau + T)
            ue = u[a] - lag * v[a]
        else:
            v[a] = 0.0
            ue = u[a]
        acc = 0.0
        for i in range(N):
            acc += w[i, a] * contact_force(X[i, a, 0], X[i, a, 1], X[i, a, 2], X[i, a, 3], ue, eps, fmax, 0.0)
        out[a] = acc
    nrm = int(consts[CP_NORMAL])
    fn = 0.0
    if nrm >= 0 and axes[CS_LEARN, nrm] == 0.0:
        fn = max(0.0, -axes[CS_FIXED, nrm] * out[nrm])
    for a in range(A):
        if axes[CS_FRIC, a] != 0.0:
            mu = 0.0
            for i in range(N):
                mu += w[i, a] * abs(X[i, a, 2])
            out[a] -= mu * fn * math.tanh(v[a] / consts[CP_VSLIP])


# ----------------------------------------------------------------- EKF: state (p, v), hinge output
@njit(cache=True)
def ekf2_step(x, P, g, e, q00, q01, q11, y, lmean, obs_var, obs_mean, sgn, hg, eps, lo):
    """EKF for state (p, v) per axis with output hinge(p): F = [[1, g], [0, e]], Q = [[q00, q01], [q01, q11]]
    (constant velocity: g = dt, e = 1), H = hinge'(p); then the projection p >= lo[a] (-inf: none)."""
    A = x.shape[0]
    for a in range(A):
        p = x[a, 0] + g * x[a, 1] + lmean
        v = e * x[a, 1]
        p00 = P[a, 0, 0] + 2 * g * P[a, 0, 1] + g * g * P[a, 1, 1] + q00
        p01 = e * P[a, 0, 1] + g * e * P[a, 1, 1] + q01
        p11 = e * e * P[a, 1, 1] + q11
        h0 = hinge_d(p, sgn[a], hg[a], eps)
        S = h0 * h0 * p00 + obs_var
        k0 = p00 * h0 / S
        k1 = p01 * h0 / S
        r = y[a] - hinge(p, sgn[a], hg[a], eps) - obs_mean
        x[a, 0] = max(p + k0 * r, lo[a])
        x[a, 1] = v + k1 * r
        P[a, 0, 0] = p00 - k0 * k0 * S
        P[a, 0, 1] = P[a, 1, 0] = p01 - k0 * k1 * S
        P[a, 1, 1] = p11 - k1 * k1 * S


@njit(cache=True)
def ekf2_predict(x, tau, lmean, sgn, hg, eps, out):
    for a in range(x.shape[0]):
        out[a] = hinge(x[a, 0] + tau * x[a, 1] + lmean, sgn[a], hg[a], eps)
