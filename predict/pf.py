"""Bootstrap (SIR) particle filter with log weights, ESS-triggered resampling and KLD-adaptive N."""
from __future__ import annotations

import math

import numpy as np
from statistics import NormalDist

from . import _kernels as kernels
from .fast import PF_FAST
from ._rng import FastRNG
from .base import Predictor
from .models import Model
from .resample import RESAMPLERS, iid, kld_bound


_NOBUF, _NOIDX = np.empty((0, 1)), np.empty(0, dtype=np.intp)


class ParticleFilter(Predictor):
    """Paper's prediction-based PF: importance density = prior, Gaussian (or model) likelihood.

    Weights are kept per axis in the log domain (a 60-sigma outlier cannot make NaN).
    Resampling runs only on axes whose ESS < ess_threshold * N.  The estimate is the
    weighted posterior mean of the model output after the closed-form mean transition
    to `time`, so predict() costs the same for any delay and draws no random numbers.
    particles="kld": the count adapts at each resampling (Fox 2003) within
    [kld_min, kld_max] for KL error kld_epsilon with probability 1 - kld_delta.
    """

    kind = "pf"

    def __init__(self, model: Model, particles=200, seed=0, resampler="systematic", ess_threshold=0.5,
                 kld_min=50, kld_max=5000, kld_epsilon=0.05, kld_delta=0.01):
        self.model = model
        self.adaptive = particles == "kld"
        if self.adaptive:
            if not (1 <= kld_min <= kld_max):
                raise ValueError(f"need 1 <= kld_min <= kld_max, got {kld_min}, {kld_max}")
            if not (0 < kld_epsilon and 0 < kld_delta < 1):
                raise ValueError("kld_epsilon must be > 0 and 0 < kld_delta < 1")
            self.n0 = int(kld_max)
        else:
            if isinstance(particles, str) or int(particles) != particles or particles < 1:
                raise ValueError(f"particles must be a positive integer or 'kld', got {particles!r}")
            self.n0 = int(particles)
        if resampler not in RESAMPLERS:
            raise ValueError(f"unknown resampler {resampler!r}; choose one of {sorted(RESAMPLERS)}")
        if not 0 <= ess_threshold <= 1:
            raise ValueError(f"ess_threshold is a fraction of N in [0, 1], got {ess_threshold}")
        self.resampler_name, self._resample = resampler, RESAMPLERS[resampler]
        self.ess_threshold = float(ess_threshold)
        self.kld = (int(kld_min), int(kld_max), float(kld_epsilon), NormalDist().inv_cdf(1 - kld_delta))
        self.seed = seed
        super().__init__(model.dim)

    def _reset_state(self):
        self.rng = FastRNG(np.random.default_rng(self.seed))
        self.X = None
        self.logw = self.w = None
        self.ess = np.full(self.dim, float(self.n0))
        self.resamples = 0
        self.reinits = 0
        self.rescues = 0
        self._has_rescue = type(self.model).rescue is not Model.rescue    # no-op hook: skip the call per observe
        # the fused step resamples systematically in the kernel (KLD resampling runs here, after it)
        self._fast = PF_FAST.get(type(self.model))
        self._use_fast = self._fast is not None and (self.resampler_name == "systematic" or self.adaptive)
        self._buf = self._idx = None
        self._out = np.empty(self.dim)

    @property
    def n(self) -> int:
        return self.n0 if self.X is None else self.X.shape[0]

    def _first(self, t, y, u):
        self.X = self.model.init(self.rng, self.n0, y, u)
        self._set_uniform()

    def _set_uniform(self):
        n = self.X.shape[0]
        self.logw = np.full((n, self.dim), -math.log(n))
        self.w = np.full((n, self.dim), 1.0 / n)
        self.ess = np.full(self.dim, float(n))

    def _update(self, dt, y, u):
        self._last_dt = dt           # the sample spacing: KLD pushes its candidates this far
        if self._use_fast:
            if self.adaptive:
                buf, idx = _NOBUF, _NOIDX                 # KLD resampling happens here, not in the kernel
            else:
                n = self.X.shape[0]
                if self._buf is None or self._buf.shape[0] != n:
                    self._buf = np.empty((n, self.X.shape[2]))
                    self._idx = np.empty(n, dtype=np.intp)
                buf, idx = self._buf, self._idx
            r = self._fast.step(self.model, self.rng, self.X, self.logw, self.w, self.ess, dt, y, u,
                                self.ess_threshold, buf, idx)
            if r < 0:
                self._reinit(y, u)
                return
            if r:
                self.resamples += 1
                if self.adaptive:
                    self._kld_resample()
            self._rescue(y, u)
            return
        if self.model.optimal_proposal:
            lw = self.logw.copy()
            X = self.model.propose(self.rng, self.X, dt, y, lw)
            self._weights(X, lw, y, u)
            return
        X = self.model.sample(self.rng, self.X, dt, u)
        self._weights(X, self.logw + self.model.loglik(X, y, u), y, u)

    def _weights(self, X, lw, y, u):
        """Normalise log weights (numpy), then resample low-ESS axes and rescue."""
        m = lw.max(axis=0)
        if not np.all(np.isfinite(m)):          # no particle can explain y: start again from it
            self._reinit(y, u)
            return
        w = np.exp(lw - m)
        s = w.sum(axis=0)
        w /= s
        self.X, self.w = X, w
        self.logw = lw - (m + np.log(s))
        self.ess = 1.0 / np.einsum("ij,ij->j", w, w)
        low = self.ess < self.ess_threshold * X.shape[0]
        if low.any():
            self._resample_axes(low)
        self._rescue(y, u)

    def _rescue(self, y, u):
        """Let the model replace hopeless particles (ContactModel.rescue); injected ones get weight 1/N."""
        if self._has_rescue:
            bad = self.model.rescue(self.rng, self.X, y, u)
            if bad.size:
                self.rescues += 1
                n = self.X.shape[0]
                self.w[:, bad] = 1.0 / n       # the old weights explained y badly on these axes anyway
                self.logw[:, bad] = -math.log(n)
                self.ess[bad] = n

    def _reinit(self, y, u):
        self.reinits += 1
        self.X = self.model.init(self.rng, self.X.shape[0], y, u)
        self._set_uniform()

    def _resample_axes(self, low):
        self.resamples += 1
        if self.adaptive:
            self._kld_resample()
            return
        cols = np.flatnonzero(low)
        if self.model.optimal_proposal:                            # the Gaussian PF's resampling
            kernels.gaussian_refresh(self.X, self.logw, self.w, self.ess, self.ess_threshold,
                                     self.rng.standard_normal(2 * self.X.shape[0] * cols.size))
            return
        idx = self._resample(self.rng, self.w[:, cols])
        self.X[:, cols] = np.take_along_axis(self.X[:, cols], idx[..., None], axis=0)
        n = self.X.shape[0]
        self.logw[:, cols] = -math.log(n)
        self.w[:, cols] = 1.0 / n
        self.ess[cols] = n

    def _kld_resample(self):
        """Draw i.i.d. candidates per axis; keep the shortest prefix that meets Fox's bound.

        Candidates come in growing batches (2x the current N, doubling up to kld_max), so a
        steady small N does not pay for kld_max draws."""
        nmin, nmax, eps, z = self.kld
        m = min(max(2 * self.X.shape[0], 2 * nmin), nmax)
        while True:
            idx = iid(self.rng, self.w, m)
            cand = np.stack([self.X[idx[:, a], a, :] for a in range(self.dim)], axis=1)
            # Fox counts the bins of the candidates pushed through the motion model
            # (x ~ p(x | x_prev)): counted before that, resampled duplicates of a few
            # heavy particles occupy a few bins and the bound collapses to kld_min
            moved = self.model.sample(self.rng, cand, getattr(self, "_last_dt", 1e-3), self._last_u)
            need, short = nmin, False
            for a in range(self.dim):
                bins = np.floor(moved[:, a, :] / self.model.bin_size).astype(np.int64)
                key = bins @ (np.array([1, 1_000_003, 998_244_353, 1_000_000_007], dtype=np.int64)[: bins.shape[1]])
                first = np.zeros(m, dtype=np.int64)
                first[np.unique(key, return_index=True)[1]] = 1
                n_seen = np.arange(1, m + 1)
                # Fox's loop stops at the first n >= max(n_min, bound(k(n))): checking the bound
                # alone stopped at n = 1 (one bin, bound 1) and pinned N at kld_min
                ok = np.flatnonzero((n_seen >= kld_bound(np.cumsum(first), eps, z)) & (n_seen >= nmin))
                if ok.size:
                    need = max(need, int(ok[0]) + 1)
                else:
                    short = True
            if not short or m >= nmax:
                break
            m = min(2 * m, nmax)
        need = min(m if short else need, nmax)
        self.X = np.ascontiguousarray(cand[:need])
        self._set_uniform()

    def _predict(self, tau, u):
        if self._use_fast:
            self._fast.predict(self.model, self.X, self.w, tau, u, self._out)
            return self._out.copy()
        out = self.model.output(self.model.mean(self.X, tau, u), u)
        return np.einsum("ij,ij->j", self.w, out)

    def _diag(self):
        return {"n_particles": self.n, "ess": float(self.ess.min()), "ess_axes": self.ess.tolist(),
                "resamples": self.resamples, "reinits": self.reinits, "rescues": self.rescues,
                **self.model.diagnostics()}
