"""Constant (or damped) velocity per axis: the slave's motion model, and the dynamics of ForceModel."""
from __future__ import annotations

import functools
import math

import numpy as np

from .. import _kernels as kernels
from .base import Model
from .noise import NO_MIXTURE, noise_or_gaussian

_EMPTY = np.empty(0)
#: the PF's importance density: "optimal" (p(x' | x, y), where it has a closed form) or "prior" (the paper's)
PROPOSALS = ("optimal", "prior")
#: for a Gamma law, the proposal's Gaussian stand-in for the likelihood has this many times its variance:
#: with the law's own, the Gamma's exponential tail makes the importance weights' variance infinite
GAMMA_PROPOSAL_WIDENING = 2.0
#: a transition is reused for a gap within this relative distance of the gap it was built for: live sample
#: gaps jitter by microseconds, and rebuilding it for every 1 kHz sample cost ~15 µs per filter on the
#: master's loop; over dt (1 +- 1e-3) the process covariance differs by < 0.3 %, far inside q's uncertainty
DT_REUSE = 1e-3


class MotionModel(Model):
    """Constant velocity per axis: state (p, v), white-acceleration noise q, optional Levy noise on p.

    p' = p + v dt + w_p (+ n-step sum of `state_noise`, n = dt/step), v' = v + w_v,
    cov(w) = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]; y = p + obs noise.
    The output is hinge(p) with per-axis sign _sgn, hinge mask _hg and width eps (here the identity:
    ForceModel sets them); those, _obs (the noise's kernel code), _mats, _gain, _levy_mean, _jumps and
    _lo are what the fused filter steps read (predict/fast.py).
    """

    name = "motion"
    k = 2
    linear = True
    state_names = ("position", "velocity")

    def __init__(self, dim=1, q=1.0, sigma=5e-4, obs_noise=None, state_noise=None, step=0.02,
                 v0=0.1, bin_size=(2e-3, 5e-2), tau_v=None, proposal="optimal"):
        super().__init__(dim, noise_or_gaussian(obs_noise, sigma))
        if proposal not in PROPOSALS:
            raise ValueError(f"proposal must be one of {PROPOSALS}, got {proposal!r}")
        self.proposal = proposal
        if not (q > 0 and step > 0 and v0 > 0):
            raise ValueError(f"q, step and v0 must be > 0 (got q={q}, step={step}, v0={v0})")
        if tau_v is not None and not tau_v > 0:
            raise ValueError(f"tau_v (velocity correlation time, s) must be > 0 or None, got {tau_v}")
        self.q, self.step, self.v0 = float(q), float(step), float(v0)
        self.tau_v = None if tau_v is None or math.isinf(tau_v) else float(tau_v)
        self._lo = np.full(self.dim, -np.inf)          # EKF state floor (ForceModel.for_ekf sets it)
        self.state_noise = state_noise
        self.bin_size = np.asarray(bin_size, dtype=float)
        self._cache_dt = None
        self._obs = self.obs_noise.code()
        self._sgn = np.ones(self.dim)
        self._hg = np.zeros(self.dim)
        self.eps = 1.0

    @functools.cached_property       # read per PF step; the model does not change after construction
    def optimal_proposal(self) -> bool:
        """Whether the PF draws from p(x' | x, y) (closed form only for Gaussian noise, no Levy jumps and
        the identity output) rather than from the prior, the paper's importance density."""
        return self.proposal == "optimal" and self.state_noise is None and not self._hg.any()

    @functools.cached_property
    def proposal_var(self) -> float:
        """The variance of the Gaussian that stands in for the likelihood in the proposal: the noise's own
        for a Gaussian (exact), widened for a Gamma law, whose exponential tail a Gaussian of its own
        variance would undersample."""
        return self.obs_var * (1.0 if self._obs[0] == 0.0 else GAMMA_PROPOSAL_WIDENING)

    def propose(self, rng, X, dt, y, lw):
        """The optimal proposal's draw and weight update (kernels.cv_optimal): the generic PF path's
        counterpart of the fused step (the same draws). With a Gaussian law lw comes back normalised;
        an axis with no finite weight comes back undrawn, which the PF's own check re-initialises."""
        out = np.array(X, dtype=float, order="C")
        kernels.cv_optimal(out, np.asarray(y, dtype=float), self._mats(dt)[2], self._obs, self.proposal_var,
                           rng.standard_normal(out.size), lw, np.empty(lw.shape), np.empty(lw.shape[1]))
        return out

    def _gain(self, dt):
        """(g, e): mean transition p' = p + g v, v' = e v over dt (CV: g = dt, e = 1; with a velocity
        correlation time T = tau_v, an integrated Ornstein-Uhlenbeck velocity: e = exp(-dt/T), g = T (1 - e))."""
        if self.tau_v is None:
            return dt, 1.0
        return -self.tau_v * math.expm1(-dt / self.tau_v), math.exp(-dt / self.tau_v)

    def _mats(self, dt):
        """(F, Q, L, lev): transition, process covariance, [Cholesky factor l00, l10, l11, g, e], Levy code,
        cached for repeated dt (within DT_REUSE)."""
        c = self._cache_dt
        if c is None or abs(dt - c) > DT_REUSE * dt:
            q = self.q
            g, e = self._gain(dt)
            F = np.array([[1.0, g], [0.0, e]])
            T = self.tau_v
            if T is None or dt / T < 1e-4:            # CV (or OU with dt << T: the same to 1e-4)
                Q = q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
            else:                                     # integrated OU velocity, white acceleration intensity q
                e1, e2 = -math.expm1(-dt / T), -math.expm1(-2 * dt / T)
                q11 = q * T * e2 / 2
                q01 = q * T * T * (e1 - e2 / 2)
                q00 = q * T * T * (dt - 2 * T * e1 + T * e2 / 2)
                Q = np.array([[q00, q01], [q01, q11]])
            # Cholesky of the 2x2 block in closed form (Q is singular at dt = 0).
            l00 = math.sqrt(max(Q[0, 0], 0.0))
            l10 = Q[0, 1] / l00 if l00 > 0 else 0.0
            l11 = math.sqrt(max(Q[1, 1] - l10 * l10, 0.0))
            if self.state_noise is not None:
                Q = Q.copy()
                Q[0, 0] += (dt / self.step) * self.state_noise.var
                lev = self.state_noise.code(dt / self.step)
            else:
                lev = np.array([-1.0, 0, 0, 0, 0, *NO_MIXTURE])
            self._cache_dt, self._cache = dt, (F, Q, np.array([l00, l10, l11, g, e]), lev)
        return self._cache

    def _levy_mean(self, dt):
        return 0.0 if self.state_noise is None else (dt / self.step) * self.state_noise.mean

    def _jumps(self, gen, dt, n):
        """n Levy increments of p over dt from the numpy Generator `gen` (empty without state noise)."""
        if self.state_noise is None or dt <= 0:
            return _EMPTY
        return np.ascontiguousarray(self.state_noise.sample_sum(gen, dt / self.step, n), dtype=float)

    def init(self, rng, n, y, u=None):
        X = np.empty((n, self.dim, 2))
        X[:, :, 0] = self._signal_init(y) + math.sqrt(self.obs_var) * rng.standard_normal((n, self.dim))
        X[:, :, 1] = self.v0 * rng.standard_normal((n, self.dim))
        return X

    def _signal_init(self, y):
        return y - self.obs_mean

    def prior(self, y, u=None):
        x = np.zeros((self.dim, 2))
        x[:, 0] = self._signal_init(y)
        P = np.zeros((self.dim, 2, 2))
        P[:, 0, 0] = self.obs_var
        P[:, 1, 1] = self.v0 ** 2
        return x, P

    def sample(self, rng, X, dt, u=None):
        _, _, L, _ = self._mats(dt)
        out = np.array(X, dtype=float, order="C")
        n = out.size // 2
        J = self._jumps(getattr(rng, "gen", rng), dt, n)      # first: from the numpy Generator, as the fused step
        kernels.cv_sample(out.reshape(-1, self.dim, 2), dt, L, rng.standard_normal(2 * n), J)
        return out

    def loglik(self, X, y, u=None):
        lw = np.zeros(X.shape[:2])
        kernels.cv_loglik(np.ascontiguousarray(X), y, lw, self._obs, self._sgn, self._hg, self.eps)
        return lw

    def output(self, X, u=None):
        S = np.ascontiguousarray(X[..., 0], dtype=float)
        out = np.empty_like(S)
        kernels.cv_output(S.reshape(-1, self.dim), self._sgn, self._hg, self.eps, out.reshape(-1, self.dim))
        return out

    def jac_h(self, x, u=None):
        S = np.ascontiguousarray(x[..., 0], dtype=float)
        d = np.empty_like(S)
        kernels.cv_output_d(S.reshape(-1, self.dim), self._sgn, self._hg, self.eps, d.reshape(-1, self.dim))
        H = np.zeros(x.shape)
        H[..., 0] = d
        return H

    def project(self, x):
        """EKF state constraint (projection of the mean): latent force >= the floor on hinge axes."""
        np.maximum(x[..., 0], self._lo, out=x[..., 0])
        return x

    def mean(self, X, dt, u=None):
        g, e = self._gain(dt)
        out = X.copy()
        out[..., 0] += g * X[..., 1] + self._levy_mean(dt)
        out[..., 1] *= e
        return out

    def jac_f(self, x, dt, u=None):
        return np.broadcast_to(self._mats(dt)[0], x.shape[:-1] + (2, 2))

    def cov_q(self, x, dt):
        return np.broadcast_to(self._mats(dt)[1], x.shape[:-1] + (2, 2))
