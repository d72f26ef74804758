"""numba kernels of the built-in models and the fused PF/EKF steps (one compiled call per observe).

At N=200 a numpy PF step is call overhead (~17 calls); fusing sample, weight,
normalise and systematic resampling into one call removes it.  Random numbers come
from the filter's own FastRNG stream (_rng.py: seeded from its numpy Generator);
the fused kernels draw from its state directly, the model methods through
rng.standard_normal/random, in the same order, so both paths give equal numbers.  The model methods in
models.py call these same kernels, so there is one implementation of each equation.
Noise laws are passed as a code array (kind, a, b, offset, log-normaliser):
kind -1 none, 0 Gaussian (a = sd), 1 Gamma (a = shape, b = scale).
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
    if z <= 0.0:
        return NEG_INF
    return (nz[1] - 1.0) * math.log(z) - z / nz[2] - nz[4]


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


@njit(cache=True)
def cv_predict(X, w, tau, lmean, sgn, hg, eps, out):
    """tau: the mean transition's gain g(tau) on v (tau itself for constant velocity)."""
    N, A, _ = X.shape
    for a in range(A):
        acc = 0.0
        for i in range(N):
            acc += w[i, a] * hinge(X[i, a, 0] + tau * X[i, a, 1] + lmean, sgn[a], hg[a], eps)
        out[a] = acc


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


# ----------------------------------------------------------------- input-aware contact
@njit(cache=True, inline="always")
def contact_force(side, c, logk, b, u, eps, fmax, fr):
    """side != 0: a one-sided hinge, f = -side * min(k eps softplus(side (u - c) / eps), fmax): its sign is
    fixed (the obstacle can only push the tip out, never pull).  side == 0: a level b plus Coulomb
    friction, f = b - mu * fr with mu stored in the log-stiffness slot and fr = |f_n| * tanh(v / v_s)."""
    if side == 0.0:
        return b - abs(logk) * fr
    return -side * min(math.exp(logk) * eps * softplus(side * (u - c) / eps), fmax)


@njit(cache=True)
def contact_sample(X, sq, pflip, Z, U):
    """In place: Gaussian random walks (sq: (A, 3) sds per axis; Z: >= 3*N*A normals); side redrawn
    where U < pflip[axis] (U/pflip is uniform given U < pflip, so the same uniform picks the new side).
    mu (the log-k slot of a friction axis) is kept >= 0."""
    N, A, _ = X.shape
    for i in range(N):
        for a in range(A):
            j = i * A + a
            X[i, a, 1] += sq[a, 0] * Z[3 * j]
            X[i, a, 2] += sq[a, 1] * Z[3 * j + 1]
            X[i, a, 3] += sq[a, 2] * Z[3 * j + 2]
            if U[j] < pflip[a]:
                X[i, a, 0] = min(float(int(U[j] / pflip[a] * 3.0)), 2.0) - 1.0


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
def contact_predict(X, w, u, eps, fmax, fr, out):
    N, A, _ = X.shape
    for a in range(A):
        acc = 0.0
        for i in range(N):
            acc += w[i, a] * contact_force(X[i, a, 0], X[i, a, 1], X[i, a, 2], X[i, a, 3], u[a], eps, fmax, fr[a])
        out[a] = acc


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
    """idx[:m] = systematic draws (offset u0 in [0,1)) from column a of w."""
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


@njit(cache=True)
def resample_low(uoff, X, lw, w, ess, thr, buf, idx):
    """Systematic resampling of the axes whose ESS < thr * N, in place; returns how many.

    uoff: one uniform offset per low axis, in axis order (drawn only when needed).
    """
    N, A, K = X.shape
    count = 0
    lu = -math.log(N)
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
            w[i, a] = 1.0 / N
            lw[i, a] = lu
        ess[a] = N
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


@njit(cache=True)
def cv_pf_step(state, X, lw, w, ess, dt, y, L, jumps, obs, sgn, hg, eps, thr, norm, buf, idx):
    """One fused observe: sample over dt, weight, normalise, systematic resampling of the axes
    whose ESS < thr*N when buf is non-empty (else the caller resamples); returns their number,
    -1 = degenerate.  norm=False stops after the weights (large N: numpy's SIMD exp is faster)."""
    Z = np.empty(2 * X.shape[0] * X.shape[1])
    fill_normal(state, Z)
    cv_sample(X, dt, L, Z, jumps)
    cv_loglik(X, y, lw, obs, sgn, hg, eps)
    if not norm:
        return 0
    if not normalise(lw, w, ess):
        return -1
    return _resample_fused(state, X, lw, w, ess, thr, buf, idx)


@njit(cache=True)
def contact_pf_step(state, X, lw, w, ess, y, u, sq, pflip, obs, eps, fmax, fr, thr, minres, norm, buf, idx):
    """Fused observe for the contact model (as cv_pf_step)."""
    n = X.shape[0] * X.shape[1]
    Z = np.empty(3 * n)
    fill_normal(state, Z)
    U = np.empty(n)
    fill_uniform(state, U)
    contact_sample(X, sq, pflip, Z, U)
    contact_loglik(X, y, u, lw, obs, eps, fmax, fr, minres)
    if not norm:
        return 0
    if not normalise(lw, w, ess):
        return -1
    return _resample_fused(state, X, lw, w, ess, thr, buf, idx)


# ----------------------------------------------------------------- contact: the whole observe in one call
# Per-axis bookkeeping of ContactModel lives in one (CS_ROWS, A) float array S (rows below) and the
# constants in one parameter vector P, so the per-sample work (input velocity, friction term, walk
# sds, side commit, rescue check) runs here instead of in Python.
CS_V, CS_ULAST, CS_UEFF, CS_FR, CS_STREAK, CS_LEARN, CS_FIXED, CS_MINRES, CS_FRIC, CS_BAD = range(10)
CS_ROWS = 10
# P: 0 eps, 1 fmax, 2 lag, 3 v_slip, 4 flip_rate, 5 q_c, 6 q_logk, 7 q_b, 8 q_mu, 9 obs sd, 10 obs mean,
#    11 commit_n, 12 normal axis (-1: none), 13 has u_last (0/1), 14 fn (|normal force| at the last sample)
CP_SIZE = 15


@njit(cache=True)
def contact_input(S, P, u, dt):
    """The input's 10 ms EMA velocity, u_eff = u - lag v and the friction term (ContactModel._observe_input)."""
    A = u.shape[0]
    has = P[13] != 0.0
    a = min(1.0, dt / 0.01)
    for j in range(A):
        if has and dt > 0:
            S[CS_V, j] = (1 - a) * S[CS_V, j] + a * (u[j] - S[CS_ULAST, j]) / dt
        S[CS_ULAST, j] = u[j]
        S[CS_UEFF, j] = u[j] - P[2] * S[CS_V, j]
        S[CS_FR, j] = P[14] * math.tanh(S[CS_V, j] / P[3]) if S[CS_FRIC, j] != 0.0 else 0.0
    P[13] = 1.0


@njit(cache=True)
def contact_walk(S, P, dt, sq, pflip):
    """Random-walk sds (A, 3) and side-flip probabilities (A,) over dt (ContactModel._walk)."""
    A = S.shape[1]
    s0, s1, s2 = math.sqrt(P[5] * dt), math.sqrt(P[6] * dt), math.sqrt(P[7] * dt)
    sm = math.sqrt(P[8] * dt)
    pf = -math.expm1(-P[4] * dt)
    for a in range(A):
        sq[a, 0] = s0
        sq[a, 1] = sm if S[CS_FRIC, a] != 0.0 else s1
        sq[a, 2] = s2
        pflip[a] = pf if S[CS_LEARN, a] != 0.0 else 0.0


@njit(cache=True)
def contact_commit(X, y, S, P):
    """After the weights: |normal force| at this sample, side commit, and the axes no particle explains
    within 3 sd (S[CS_BAD]); returns their number (ContactModel.rescue's bookkeeping)."""
    N, A, _ = X.shape
    sd, om = P[9], P[10]
    nrm = int(P[12])
    if nrm >= 0 and S[CS_LEARN, nrm] == 0.0:
        P[14] = max(0.0, -S[CS_FIXED, nrm] * (y[nrm] - om))
    else:
        P[14] = 0.0
    for a in range(A):
        if S[CS_LEARN, a] == 0.0:
            continue
        ya = y[a] - om
        s = 1.0 if ya > 3 * sd else (-1.0 if ya < -3 * sd else 0.0)
        st = S[CS_STREAK, a]
        st = st + s if s != 0 and s * st >= 0 else s
        S[CS_STREAK, a] = st
        if abs(st) >= P[11]:
            side = -math.copysign(1.0, st)
            S[CS_LEARN, a] = 0.0
            S[CS_FIXED, a] = side
            ue = S[CS_UEFF, a]
            for i in range(N):
                if X[i, a, 0] != side:
                    X[i, a, 0] = side
                    X[i, a, 1] = ue - side * abs(ya) / math.exp(X[i, a, 2])
                X[i, a, 3] = 0.0
    nbad = 0
    lim = 3.0 * sd
    for a in range(A):
        b = S[CS_MINRES, a] > lim
        S[CS_BAD, a] = 1.0 if b else 0.0
        nbad += b
    return nbad


@njit(cache=True)
def contact_observe(state, X, lw, w, ess, dt, y, u, S, P, obs, thr, norm, buf, idx):
    """The fused contact observe: input features, walk, sample, weight (minres), normalise, systematic
    resampling of low-ESS axes (when buf is non-empty), then contact_commit.  Returns (r, nbad):
    r as cv_pf_step; nbad = -1 when the commit is left to the caller (it resamples first, or r < 0)."""
    N, A, _ = X.shape
    contact_input(S, P, u, dt)
    sq = np.empty((A, 3))
    pflip = np.empty(A)
    contact_walk(S, P, dt, sq, pflip)
    n = N * A
    Z = np.empty(3 * n)
    fill_normal(state, Z)
    U = np.empty(n)
    fill_uniform(state, U)
    contact_sample(X, sq, pflip, Z, U)
    ue = S[CS_UEFF]
    fr = S[CS_FR]
    minres = S[CS_MINRES]
    contact_loglik(X, y, ue, lw, obs, P[0], P[1], fr, minres)
    if not norm:
        return 0, -1
    if not normalise(lw, w, ess):
        return -1, -1
    r = _resample_fused(state, X, lw, w, ess, thr, buf, idx)
    if r > 0 and buf.shape[0] != N:
        return r, -1
    return r, contact_commit(X, y, S, P)


@njit(cache=True)
def contact_predict_full(X, w, u, tau, S, P, out):
    """Prediction at tau after the last sample (ContactModel.fused_predict): u_eff and velocity from the
    secant blended with the EMA velocity (T = 10 ms), hinge/level outputs, then Coulomb friction with the
    predicted normal force."""
    N, A, _ = X.shape
    T = 0.01
    has = P[13] != 0.0
    eps, fmax, lag = P[0], P[1], P[2]
    v = np.empty(A)
    for a in range(A):
        if has:
            v[a] = (u[a] - S[CS_ULAST, a] + S[CS_V, a] * T) / (tau + T)
            ue = u[a] - lag * v[a]
        else:
            v[a] = 0.0
            ue = u[a]
        acc = 0.0
        for i in range(N):
            acc += w[i, a] * contact_force(X[i, a, 0], X[i, a, 1], X[i, a, 2], X[i, a, 3], ue, eps, fmax, 0.0)
        out[a] = acc
    nrm = int(P[12])
    fn = 0.0
    if nrm >= 0 and S[CS_LEARN, nrm] == 0.0:
        fn = max(0.0, -S[CS_FIXED, nrm] * out[nrm])
    for a in range(A):
        if S[CS_FRIC, a] != 0.0:
            mu = 0.0
            for i in range(N):
                mu += w[i, a] * abs(X[i, a, 2])
            out[a] -= mu * fn * math.tanh(v[a] / P[3])
