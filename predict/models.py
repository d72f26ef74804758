"""Noise laws and state-space models shared by the PF, KF, EKF (equations: docs/predict.md).

Every built-in model is factorised per axis: a state array has shape
(..., A, k) with A = dim independent axes of k state components each, and the
true signal of an axis is one scalar.  Because prior, transition and likelihood
all factorise, a filter can weight and resample each axis on its own (exact, and
it avoids the curse of dimensionality of a joint 12-parameter particle cloud).

Transitions are defined for any dt >= 0 in closed form (CV matrix exponential,
Gaussian/Gamma Levy increments, flip probabilities), so n-step prediction over a
delay costs the same as one step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from . import _kernels as K

__all__ = ["GaussianNoise", "GammaNoise", "NoiseStream", "Model", "MotionModel", "ForceModel", "ContactModel",
           "make_model", "MODELS"]


# --------------------------------------------------------------------------- noise laws
@dataclass(frozen=True)
class GaussianNoise:
    """Zero-mean Gaussian N(0, sigma^2)."""

    sigma: float

    def __post_init__(self):
        if not (self.sigma > 0 and math.isfinite(self.sigma)):
            raise ValueError(f"GaussianNoise sigma must be > 0 and finite, got {self.sigma}")

    @property
    def mean(self) -> float:
        return 0.0

    @property
    def var(self) -> float:
        return self.sigma ** 2

    def sample(self, rng: np.random.Generator, size=None):
        return self.sigma * rng.standard_normal(size)

    def sample_sum(self, rng: np.random.Generator, n: float, size=None):
        """Sum of n i.i.d. draws (n may be fractional: Brownian increment)."""
        return (self.sigma * math.sqrt(max(n, 0.0))) * rng.standard_normal(size)

    def logpdf(self, x):
        return -0.5 * (np.asarray(x) / self.sigma) ** 2 - math.log(self.sigma * math.sqrt(2 * math.pi))

    def code(self, n=1.0):
        """Kernel code of the n-step sum (see _kernels)."""
        sd = self.sigma * math.sqrt(max(n, 0.0))
        return np.array([0.0, sd, 0.0, 0.0, math.log(sd * math.sqrt(2 * math.pi)) if sd > 0 else 0.0])


@dataclass(frozen=True)
class GammaNoise:
    """Gamma(shape alpha, scale theta) noise; density x^(a-1) e^(-x/theta) / (Gamma(a) theta^a).

    centred=True (default) subtracts the mean alpha*theta so the noise is zero-mean
    but still right-skewed; centred=False is the paper's literal one-sided law (x >= 0).
    The paper's beta is ambiguous (rate in its formula, scale in its text): here
    it is only ever `scale`; see docs/predict.md for the per-stream SI defaults.
    """

    shape: float
    scale: float
    centred: bool = True

    def __post_init__(self):
        for name in ("shape", "scale"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"GammaNoise {name} must be > 0 and finite, got {v}")

    @property
    def offset(self) -> float:
        return self.shape * self.scale if self.centred else 0.0

    @property
    def mean(self) -> float:
        return 0.0 if self.centred else self.shape * self.scale

    @property
    def var(self) -> float:
        return self.shape * self.scale ** 2

    def sample(self, rng: np.random.Generator, size=None):
        return rng.gamma(self.shape, self.scale, size) - self.offset

    def sample_sum(self, rng: np.random.Generator, n: float, size=None):
        """Sum of n i.i.d. draws in one draw: Gamma(n*shape, scale) (Gamma process for fractional n)."""
        if n <= 0:
            return np.zeros(size)
        return rng.gamma(n * self.shape, self.scale, size) - n * self.offset

    def logpdf(self, x):
        from scipy.special import gammaln          # here: importing scipy.special costs ~0.3 s

        z = np.asarray(x, dtype=float) + self.offset
        a, th = self.shape, self.scale
        with np.errstate(divide="ignore", invalid="ignore"):
            lp = (a - 1) * np.log(np.where(z > 0, z, 1.0)) - z / th - a * math.log(th) - gammaln(a)
        return np.where(z > 0, lp, -np.inf)

    def code(self, n=1.0):
        """Kernel code of the n-step sum Gamma(n*shape, scale) (see _kernels)."""
        a = n * self.shape
        lc = a * math.log(self.scale) + math.lgamma(a) if a > 0 else 0.0
        return np.array([1.0, a, self.scale, n * self.offset, lc])


class NoiseStream:
    """``law.sample(rng, dim)`` once per call, drawn ``block`` rows at a time.

    A Generator produces variates sequentially, so a (block, dim) draw holds the
    same values as block draws of dim (tests check it for both laws): the stream
    is the per-tick draw, without numpy's per-call cost on every tick. The rows
    it returns are read-only views.
    """

    def __init__(self, law, rng: np.random.Generator, dim: int, block: int = 1024):
        for name, v in (("dim", dim), ("block", block)):
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"NoiseStream {name} must be a positive integer, got {v!r}")
        self.law, self.rng, self.dim, self.block = law, rng, int(dim), int(block)
        self._rows = np.empty((0, self.dim))
        self._i = 0

    def next(self) -> np.ndarray:
        """The next ``dim`` values of the stream, shape (dim,)."""
        if self._i == len(self._rows):
            self._rows = np.asarray(self.law.sample(self.rng, (self.block, self.dim)), dtype=float)
            self._rows.flags.writeable = False
            self._i = 0
        self._i += 1
        return self._rows[self._i - 1]


def _noise(law, default_sigma: float):
    return GaussianNoise(default_sigma) if law is None else law


# --------------------------------------------------------------------------- model protocol
class Model:
    """Per-axis state-space model; see the module docstring for array shapes.

    Subclasses implement: init, prior, sample, mean, output, jac_f, cov_q, jac_h.
    loglik and the noise bookkeeping are shared.
    """

    name = "model"
    k = 1
    linear = False
    needs_input = False
    state_names: tuple[str, ...] = ()

    def __init__(self, dim: int, obs_noise):
        if int(dim) != dim or dim < 1:
            raise ValueError(f"dim must be a positive integer, got {dim!r}")
        self.dim = int(dim)
        self.obs_noise = obs_noise

    def loglik(self, X, y, u=None):
        """log p(y | x) per particle and axis, shape (N, A)."""
        return self.obs_noise.logpdf(y - self.output(X, u))

    @property
    def obs_mean(self) -> float:
        return self.obs_noise.mean

    @property
    def obs_var(self) -> float:
        return self.obs_noise.var

    def linear_surrogate(self) -> "Model":
        """The linear model a plain KF runs on for this stream."""
        if self.linear:
            return self
        raise ValueError(f"model {self.name!r} has no linear surrogate for a Kalman filter; use 'pf'")


# --------------------------------------------------------------------------- constant velocity
class MotionModel(Model):
    """Constant velocity per axis: state (p, v), white-acceleration noise q, optional Levy noise on p.

    p' = p + v dt + w_p (+ n-step sum of `state_noise`, n = dt/step), v' = v + w_v,
    cov(w) = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]; y = p + obs noise.
    """

    name = "motion"
    k = 2
    linear = True
    state_names = ("position", "velocity")

    def __init__(self, dim=1, q=1.0, sigma=5e-4, obs_noise=None, state_noise=None, step=0.02,
                 v0=0.1, bin_size=(2e-3, 5e-2), tau_v=None):
        super().__init__(dim, _noise(obs_noise, sigma))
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

    def _gain(self, dt):
        """(g, e): mean transition p' = p + g v, v' = e v over dt (CV: g = dt, e = 1; with a velocity
        correlation time T = tau_v, an integrated Ornstein-Uhlenbeck velocity: e = exp(-dt/T), g = T (1 - e))."""
        if self.tau_v is None:
            return dt, 1.0
        return -self.tau_v * math.expm1(-dt / self.tau_v), math.exp(-dt / self.tau_v)

    def _mats(self, dt):
        """(F, Q, L, lev): transition, process covariance, [Cholesky factor l00, l10, l11, g, e], Levy code,
        cached for repeated dt."""
        c = self._cache_dt
        if c is None or abs(dt - c) > 1e-12 * dt:     # jittery float gaps (t[k] - t[k-1]) still hit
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
                lev = np.array([-1.0, 0, 0, 0, 0])
            self._cache_dt, self._cache = dt, (F, Q, np.array([l00, l10, l11, g, e]), lev)
        return self._cache

    def _levy_mean(self, dt):
        return 0.0 if self.state_noise is None else (dt / self.step) * self.state_noise.mean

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

    def _draws(self, rng, dt, shape):
        """Draws for one transition: 2 normals per state row, Levy jumps (from the numpy Generator) or empty."""
        n = 1
        for d in shape:
            n *= d
        if self.state_noise is None or dt <= 0:
            J = _EMPTY
        else:
            J = np.ascontiguousarray(self.state_noise.sample_sum(getattr(rng, "gen", rng), dt / self.step, n),
                                     dtype=float)
        return rng.standard_normal(2 * n), J

    def sample(self, rng, X, dt, u=None):
        _, _, L, _ = self._mats(dt)
        out = np.array(X, dtype=float, order="C")
        Z, J = self._draws(rng, dt, out.shape[:-1])
        K.cv_sample(out.reshape(-1, self.dim, 2), dt, L, Z, J)
        return out

    def loglik(self, X, y, u=None):
        lw = np.zeros(X.shape[:2])
        K.cv_loglik(np.ascontiguousarray(X), y, lw, self._obs, self._sgn, self._hg, self.eps)
        return lw

    def output(self, X, u=None):
        S = np.ascontiguousarray(X[..., 0], dtype=float)
        out = np.empty_like(S)
        K.cv_output(S.reshape(-1, self.dim), self._sgn, self._hg, self.eps, out.reshape(-1, self.dim))
        return out

    def jac_h(self, x, u=None):
        S = np.ascontiguousarray(x[..., 0], dtype=float)
        d = np.empty_like(S)
        K.cv_output_d(S.reshape(-1, self.dim), self._sgn, self._hg, self.eps, d.reshape(-1, self.dim))
        H = np.zeros(x.shape)
        H[..., 0] = d
        return H

    # fused fast paths (ParticleFilter / ExtendedKalmanFilter use them when present)
    def fused_step(self, rng, X, lw, w, ess, dt, y, u, thr, norm, buf, idx):
        L = self._mats(dt)[2]
        if self.state_noise is None or dt <= 0:
            J = _EMPTY
        else:
            J = np.ascontiguousarray(self.state_noise.sample_sum(rng.gen, dt / self.step, X.shape[0] * self.dim),
                                     dtype=float)
        return K.cv_pf_step(rng.state, X, lw, w, ess, dt, y, L, J, self._obs, self._sgn, self._hg, self.eps,
                            thr, norm, buf, idx)

    def fused_predict(self, X, w, tau, u, out):
        K.cv_predict(X, w, self._gain(tau)[0], 0.0 if self.state_noise is None else self._levy_mean(tau), self._sgn, self._hg,
                     self.eps, out)

    def ekf_step(self, x, P, dt, y, u):
        F, Q = self._mats(dt)[:2]
        K.ekf2_step(x, P, F[0, 1], F[1, 1], Q[0, 0], Q[0, 1], Q[1, 1], y, self._levy_mean(dt), self.obs_var,
                    self.obs_mean, self._sgn, self._hg, self.eps, self._lo)

    def ekf_predict(self, x, tau, u, out):
        K.ekf2_predict(x, self._gain(tau)[0], 0.0 if self.state_noise is None else self._levy_mean(tau), self._sgn,
                       self._hg, self.eps, out)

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



# --------------------------------------------------------------------------- one-sided force
class ForceModel(MotionModel):
    """Signal-only contact force: CV dynamics on a latent unclipped force s, a hinge output.

    y = side * eps * softplus(s / eps) + noise   (side = +1 or -1: one-sided, f = 0 out
    of contact, onset/release where s crosses 0);  side = 0: y = s (a two-sided axis,
    e.g. friction).  side is a scalar or one value per axis.
    """

    name = "force"
    linear = False
    state_names = ("latent_force", "latent_rate")

    def __init__(self, dim=1, q=1e4, sigma=0.5, obs_noise=None, state_noise=None, step=1e-3,
                 v0=10.0, side=1, eps=0.05, bin_size=(0.2, 200.0), tau_v=None, ekf_eps=None, ekf_floor=2.0):
        super().__init__(dim, q=q, sigma=sigma, obs_noise=obs_noise, state_noise=state_noise,
                         step=step, v0=v0, bin_size=bin_size, tau_v=tau_v)
        side = np.broadcast_to(np.asarray(side, dtype=float), (self.dim,)).copy()
        if not np.all(np.isin(side, (-1.0, 0.0, 1.0))):
            raise ValueError(f"force model side must be -1, 0 or +1 per axis, got {side}")
        if not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps}")
        if ekf_eps is not None and not ekf_eps > 0:
            raise ValueError(f"ekf_eps must be > 0 or None, got {ekf_eps}")
        if not ekf_floor >= 0:
            raise ValueError(f"ekf_floor must be >= 0 (inf: no floor), got {ekf_floor}")
        self.side, self.eps = side, float(eps)
        self._hg = (side != 0).astype(float)
        self._sgn = np.where(side != 0, side, 1.0)
        self._kw = dict(dim=dim, q=q, obs_noise=self.obs_noise, state_noise=state_noise, step=step, v0=v0,
                        side=side, bin_size=bin_size, tau_v=tau_v)
        # the EKF's output: the hinge smoothed to about the noise scale, and a floor on the latent force
        self.ekf_eps = float(ekf_eps) if ekf_eps is not None else max(self.eps, math.sqrt(self.obs_var))
        self.ekf_floor = float(ekf_floor)

    def for_ekf(self) -> "ForceModel":
        """The model an EKF runs on: the same dynamics and noise, the hinge width ekf_eps (default: the noise
        sd; slope logistic(s/ekf_eps)) and the projection s >= -ekf_floor*ekf_eps on one-sided axes, so the
        output's slope stays >= logistic(-ekf_floor) (0.12 at the default 2) and the filter cannot lock up
        out of contact.  It is still linearised: the hinge bends within a few ekf_eps of the onset."""
        m = ForceModel(eps=self.ekf_eps, ekf_eps=self.ekf_eps, ekf_floor=self.ekf_floor, **self._kw)
        m._lo = np.where(self._hg > 0, -self.ekf_floor * self.ekf_eps, -np.inf)
        return m

    def _signal_init(self, y):
        return self._sgn * (np.asarray(y, dtype=float) - self.obs_mean)

    def linear_surrogate(self):
        return MotionModel(self.dim, q=self.q, obs_noise=self.obs_noise, state_noise=self.state_noise,
                           step=self.step, v0=self.v0, bin_size=self.bin_size, tau_v=self.tau_v)


# --------------------------------------------------------------------------- input-aware contact
class ContactModel(Model):
    """Input-aware environment model: force = function of the receiver's own position u.

    Per axis, state (side, c, log k, b).  side != 0 (obstacle on the +/- side of the plane u = c): a
    one-sided hinge f = -side * min(k eps softplus(side (u_eff - c) / eps), f_max) whose sign is fixed
    (a wall pushes, never pulls); side = 0: a level b plus, on friction axes, Coulomb friction
    -mu |f_n| tanh(v / v_slip) (mu in the log-k slot, f_n the normal force of the hinge axis, v the
    velocity of u along the axis).  u_eff = u - lag * v (the remote tip follows u with a lag).
    A learned side is committed after `commit_n` consecutive clear samples of one sign and never
    changes after that (no flips on release transients).  See docs/predict.md.
    """

    name = "contact"
    k = 4
    needs_input = True
    state_names = ("side", "location", "log_stiffness", "offset")

    def __init__(self, dim=1, sigma=0.5, obs_noise=None, q_c=1e-5, q_logk=0.1, q_b=0.01,
                 flip_rate=0.0, c_range=0.05, k_min=100.0, k_max=1e4, b0=0.2, eps=2e-4, inject=0.05, f_max=20.0,
                 side=None, friction=True, mu_max=1.0, q_mu=0.01, v_slip=0.005, lag=0.0, commit_n=10,
                 bin_size=(1.0, 1e-3, 0.1, 0.05)):
        super().__init__(dim, _noise(obs_noise, sigma))
        if not (0 < k_min < k_max):
            raise ValueError(f"need 0 < k_min < k_max, got {k_min}, {k_max}")
        self.q = np.array([q_c, q_logk, q_b], dtype=float)
        if np.any(self.q < 0) or q_mu < 0:
            raise ValueError("q_c, q_logk, q_b, q_mu must be >= 0")
        if not (v_slip > 0 and lag >= 0 and mu_max >= 0 and commit_n >= 1):
            raise ValueError("need v_slip > 0, lag >= 0, mu_max >= 0, commit_n >= 1")
        self.flip_rate, self.c_range, self.b0, self.eps = float(flip_rate), float(c_range), float(b0), float(eps)
        self.logk_range = (math.log(k_min), math.log(k_max))
        self.bin_size = np.asarray(bin_size, dtype=float)
        self._obs = self.obs_noise.code()
        self.inject = float(inject)
        if not f_max > 0:
            raise ValueError(f"f_max must be > 0, got {f_max}")
        self.f_max = float(f_max)
        fixed = np.full(self.dim, np.nan) if side is None else np.broadcast_to(
            np.asarray(side, dtype=float), (self.dim,)).copy()
        if not np.all(np.isnan(fixed) | np.isin(fixed, (-1.0, 0.0, 1.0))):
            raise ValueError(f"contact side must be -1, 0, +1 or nan (learn) per axis, got {side}")
        self._learn0, self._fixed0 = np.isnan(fixed), np.nan_to_num(fixed)
        # friction axes: fixed side 0, with a hinge axis (learned or fixed non-zero) to take |f_n| from
        hinge_axes = np.flatnonzero(self._learn0 | (self._fixed0 != 0))
        self._normal = int(hinge_axes[0]) if hinge_axes.size else -1
        self._fric = (~self._learn0) & (self._fixed0 == 0) & bool(friction) & (self._normal >= 0)
        self.mu_max, self.q_mu, self.v_slip, self.lag = float(mu_max), float(q_mu), float(v_slip), float(lag)
        self.commit_n = int(commit_n)
        # per-axis bookkeeping in one array and the constants in one vector, so the fused kernel
        # (_kernels.contact_observe) does the per-sample work; the attributes below are views into them
        self._S = np.zeros((K.CS_ROWS, self.dim))
        self._P = np.zeros(K.CP_SIZE)
        self._P[:13] = (self.eps, self.f_max, self.lag, self.v_slip, self.flip_rate, q_c, q_logk, q_b, self.q_mu,
                        math.sqrt(self.obs_var), self.obs_mean, self.commit_n, self._normal)
        S = self._S
        self._v, self._u_last_arr, self._ueff, self._fr = S[K.CS_V], S[K.CS_ULAST], S[K.CS_UEFF], S[K.CS_FR]
        self._streak, self._learn, self._fixed = S[K.CS_STREAK], S[K.CS_LEARN], S[K.CS_FIXED]
        self._minres, self._bad = S[K.CS_MINRES], S[K.CS_BAD]
        S[K.CS_FRIC] = self._fric
        self._sq, self._pflip = np.empty((self.dim, 3)), np.empty(self.dim)
        self._nbad = -1
        self.reset()

    def reset(self):
        """Per-stream bookkeeping (committed sides, the input's velocity): called at init."""
        S = self._S
        S[K.CS_LEARN], S[K.CS_FIXED] = self._learn0, self._fixed0
        for r in (K.CS_STREAK, K.CS_MINRES, K.CS_ULAST, K.CS_V, K.CS_FR, K.CS_UEFF, K.CS_BAD):
            S[r] = 0.0
        self._P[13] = self._P[14] = 0.0          # no input seen yet; |f_n| = 0
        self._nbad = -1

    @property
    def _u_last(self):
        return self._u_last_arr.copy() if self._P[13] else None

    @property
    def _fn(self) -> float:
        return float(self._P[14])

    def committed_sides(self) -> list:
        """Per axis: the committed/fixed side (-1, 0, +1), or NaN while still learning it."""
        return [float("nan") if l else float(f) for l, f in zip(self._learn, self._fixed)]

    # -- input features (deterministic, shared by all particles) -------------------------------
    def _observe_input(self, u, dt):
        K.contact_input(self._S, self._P, self._uvec(u), float(dt))
        return self._ueff

    def _uvec(self, u):
        if u is None:
            self._u(u)
        if type(u) is not np.ndarray or u.dtype is not _F64 or u.ndim != 1:
            u = np.asarray(u, dtype=float).reshape(-1)
        return u

    def _predict_input(self, u, tau):
        """u_eff and the velocity at prediction time: the secant from the last sample blended with
        the last velocity (T = 10 ms), so tau = 0 gives the observation-time value."""
        u = np.asarray(self._u(u), dtype=float)
        if not self._P[13]:
            return u, np.zeros(self.dim)
        T = 0.01
        v = (u - self._u_last_arr + self._v * T) / (tau + T)
        return u - self.lag * v, v

    def init(self, rng, n, y, u=None):
        self.reset()
        ue = self._observe_input(u, 0.0)
        X = np.empty((n, self.dim, 4))
        X[..., 0] = np.where(self._learn, rng.integers(-1, 2, (n, self.dim)), self._fixed)
        X[..., 1] = ue + rng.uniform(-self.c_range, self.c_range, (n, self.dim))
        X[..., 2] = rng.uniform(*self.logk_range, (n, self.dim))
        X[..., 3] = self.b0 * rng.standard_normal((n, self.dim))
        X[:, self._fric, 2] = rng.uniform(0.0, self.mu_max, (n, int(self._fric.sum())))
        return X

    def _u(self, u):
        if u is None:
            raise ValueError("model 'contact' needs u (the receiver's own position, one value per axis)")
        return u

    def _walk(self, dt):
        K.contact_walk(self._S, self._P, float(dt), self._sq, self._pflip)
        return self._sq, self._pflip

    def sample(self, rng, X, dt, u=None):
        out = np.array(X, dtype=float, order="C")
        n = out.size // 4
        self._observe_input(u, dt)
        K.contact_sample(out.reshape(-1, self.dim, 4), *self._walk(dt), rng.standard_normal(3 * n), rng.random(n))
        return out

    def mean(self, X, dt, u=None):
        return X                     # random walks: the mean parameter stays where it is

    def output(self, X, u=None):
        X = np.ascontiguousarray(X, dtype=float)
        flat = X.reshape(-1, self.dim, 4)
        out = np.empty(flat.shape[:2])
        K.contact_output(flat, np.asarray(self._u(u), dtype=float) - self.lag * self._v, self.eps, self.f_max,
                         self._fr, out)
        return out.reshape(X.shape[:-1])

    def loglik(self, X, y, u=None):
        lw = np.zeros(X.shape[:2])
        K.contact_loglik(np.ascontiguousarray(X), y, self._ueff, lw, self._obs, self.eps, self.f_max, self._fr,
                         self._minres)
        return lw

    def fused_step(self, rng, X, lw, w, ess, dt, y, u, thr, norm, buf, idx):
        r, self._nbad = K.contact_observe(rng.state, X, lw, w, ess, dt, y, self._uvec(u), self._S, self._P,
                                          self._obs, thr, norm, buf, idx)
        return r

    def _commit(self, X, y):
        """|f_n| at this sample, then commit a learned side after commit_n consecutive samples beyond
        3 sd of one sign (from then on the axis's side is fixed, all particles take it, it never flips);
        returns how many axes no particle explains within 3 sd (kernel: _kernels.contact_commit)."""
        return K.contact_commit(X, y, self._S, self._P)

    def rescue(self, rng, X, y, u):
        """Sensor resetting: on axes where no particle explains y within 3 sd, replace a fraction
        `inject` of the particles by hypotheses that fit (u, y) exactly: on a learned axis half a hinge
        (side from the sign of y, k from its prior, c = u - side * |y| / k) and half a level (side 0, b = y);
        on a fixed hinge axis only hinges of its side, and only if y pushes the right way; on a level
        axis a level.  Returns the axes touched (a heuristic mixture proposal; inject=0 turns it off).
        The bookkeeping before it (_commit) already ran in the fused kernel when _nbad >= 0."""
        nbad, self._nbad = self._nbad, -1
        if nbad < 0:
            nbad = self._commit(X, y)
        m = int(math.ceil(self.inject * X.shape[0]))
        if nbad == 0 or m == 0:
            return _NOAXES
        touched = []
        for a in np.flatnonzero(self._bad):
            ya = y[a] - self.obs_mean
            if self._learn[a]:
                side = np.where(np.arange(m) % 2 == 0, -1.0 if ya > 0 else 1.0, 0.0)
            elif self._fixed[a] != 0:
                if -self._fixed[a] * ya <= 0:          # a 'pull' on a wall axis is noise: nothing to fit
                    continue
                side = np.full(m, self._fixed[a])
            else:
                side = np.zeros(m)
            rows = rng.choice(X.shape[0], m, replace=False)
            logk = rng.uniform(*self.logk_range, m)
            X[rows, a, 0] = side
            X[rows, a, 1] = self._ueff[a] - side * abs(ya) / np.exp(logk)
            X[rows, a, 2] = np.where(side == 0.0, X[rows, a, 2] if self._fric[a] else logk, logk)
            X[rows, a, 3] = np.where(side == 0.0, ya + (np.abs(X[rows, a, 2]) * self._fr[a] if self._fric[a] else 0.0), 0.0)
            touched.append(a)
        return np.asarray(touched, dtype=np.intp)

    def fused_predict(self, X, w, tau, u, out):
        K.contact_predict_full(X, w, self._uvec(u), tau, self._S, self._P, out)


_NOAXES = np.empty(0, dtype=np.intp)
_EMPTY = np.empty(0)
_F64 = np.dtype(np.float64)

MODELS = {"motion": MotionModel, "force": ForceModel, "contact": ContactModel}


def make_model(model, dim=1, **params) -> Model:
    """A model by name with its parameters, or pass a Model object through."""
    if isinstance(model, Model):
        if params:
            raise ValueError(f"model parameters {sorted(params)} given with a Model object; set them on the object")
        return model
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; choose one of {sorted(MODELS)} or pass a Model object")
    try:
        return MODELS[model](dim=dim, **params)
    except TypeError as e:
        raise ValueError(f"bad parameter for model {model!r}: {e}") from None
