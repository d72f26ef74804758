"""Input-aware contact: the force as a function of the receiver's own position (the master's pf_contact)."""
from __future__ import annotations

import math

import numpy as np

from .. import _kernels as kernels
from .base import _NOAXES, Model
from .noise import noise_or_gaussian

_F64 = np.dtype(np.float64)


class ContactModel(Model):
    """Input-aware environment model: force = function of the receiver's own position u.

    Per axis, state (side, c, log k, b).  side != 0 (obstacle on the +/- side of the plane u = c): a
    one-sided hinge f = -side * min(k eps softplus(side (u_eff - c) / eps), f_max) whose sign is fixed
    (a wall pushes, never pulls); side = 0: a level b plus, on friction axes, Coulomb friction
    -mu |f_n| tanh(v / v_slip) (mu in the log-k slot, f_n the normal force of the hinge axis, v the
    velocity of u along the axis).  u_eff = u - lag * v: the remote tip follows u with a lag, or leads it
    (lag < 0: an impedance controller's damping on the command's velocity pushes ahead of its position).
    A learned side is committed after `commit_n` consecutive clear samples of one sign and never
    changes after that (no flips on release transients).  See docs/predict.md.

    The per-stream bookkeeping is three float arrays the kernels update in place (layouts in
    _kernels.py): _axis_state (CS_* rows, one column per axis), _scalar_state (SC_* slots) and
    _consts (CP_* slots); the fused PF step (predict/fast.py) reads them with _obs and _uvec.
    """

    name = "contact"
    k = 4
    needs_input = True
    state_names = ("side", "location", "log_stiffness", "offset")

    def __init__(self, dim=1, sigma=0.5, obs_noise=None, q_c=1e-5, q_logk=0.1, q_b=0.01,
                 flip_rate=0.0, c_range=0.05, k_min=100.0, k_max=1e4, b0=0.2, eps=2e-4, inject=0.05, f_max=20.0,
                 side=None, friction=True, mu_max=1.0, q_mu=0.01, v_slip=0.005, lag=0.0, commit_n=10, rescue_n=3,
                 bin_size=(1.0, 1e-3, 0.1, 0.05)):
        super().__init__(dim, noise_or_gaussian(obs_noise, sigma))
        if not (0 < k_min < k_max):
            raise ValueError(f"need 0 < k_min < k_max, got {k_min}, {k_max}")
        self.q = np.array([q_c, q_logk, q_b], dtype=float)
        if np.any(self.q < 0) or q_mu < 0:
            raise ValueError("q_c, q_logk, q_b, q_mu must be >= 0")
        if not (v_slip > 0 and math.isfinite(lag) and mu_max >= 0 and commit_n >= 1 and rescue_n >= 1):
            raise ValueError("need v_slip > 0, a finite lag, mu_max >= 0, commit_n >= 1, rescue_n >= 1")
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
        self.commit_n, self.rescue_n = int(commit_n), int(rescue_n)
        self._consts = np.zeros(kernels.CP_SIZE)
        self._consts[:] = (self.eps, self.f_max, self.lag, self.v_slip, self.flip_rate, q_c, q_logk, q_b,
                           self.q_mu, math.sqrt(self.obs_var), self.obs_mean, self.commit_n, self._normal,
                           *self.logk_range)
        self._scalar_state = np.zeros(kernels.SC_SIZE)
        ax = self._axis_state = np.zeros((kernels.CS_ROWS, self.dim))
        ax[kernels.CS_FRIC] = self._fric
        # views of the rows the Python methods read
        self._v, self._ueff, self._fr = ax[kernels.CS_V], ax[kernels.CS_UEFF], ax[kernels.CS_FR]
        self._learn, self._fixed = ax[kernels.CS_LEARN], ax[kernels.CS_FIXED]
        self._minres, self._bad = ax[kernels.CS_MINRES], ax[kernels.CS_BAD]
        self._sq, self._pflip = np.empty((self.dim, 3)), np.empty(self.dim)
        self.reset()

    def reset(self):
        """Per-stream bookkeeping (committed sides, the input's velocity): called at init."""
        ax, sc = self._axis_state, self._scalar_state
        ax[kernels.CS_LEARN], ax[kernels.CS_FIXED] = self._learn0, self._fixed0
        for r in (kernels.CS_STREAK, kernels.CS_MINRES, kernels.CS_ULAST, kernels.CS_V, kernels.CS_FR,
                  kernels.CS_UEFF, kernels.CS_BAD):
            ax[r] = 0.0
        sc[kernels.SC_HAS_U] = sc[kernels.SC_FN] = 0.0     # no input seen yet; |f_n| = 0
        sc[kernels.SC_NBAD] = -1.0                         # no side commit done for rescue() yet
        self._unexplained = np.zeros(self.dim, dtype=np.int64)   # consecutive samples no particle explains

    def committed_sides(self) -> list:
        """Per axis: the committed/fixed side (-1, 0, +1), or NaN while still learning it."""
        return [float("nan") if l else float(f) for l, f in zip(self._learn, self._fixed)]

    def diagnostics(self) -> dict:
        return {"sides": self.committed_sides()}

    # -- input features (deterministic, shared by all particles) -------------------------------
    def _observe_input(self, u, dt):
        kernels.contact_input(self._axis_state, self._scalar_state, self._consts, self._uvec(u), float(dt))
        return self._ueff

    def _uvec(self, u):
        """u as a 1-D float64 array (what the kernels take); raises when u is missing."""
        if u is None:
            self._u(u)
        if type(u) is not np.ndarray or u.dtype is not _F64 or u.ndim != 1:
            u = np.asarray(u, dtype=float).reshape(-1)
        return u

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
        kernels.contact_walk(self._axis_state, self._consts, float(dt), self._sq, self._pflip)
        return self._sq, self._pflip

    def sample(self, rng, X, dt, u=None):
        out = np.array(X, dtype=float, order="C")
        n = out.size // 4
        self._observe_input(u, dt)
        kernels.contact_sample(out.reshape(-1, self.dim, 4), *self._walk(dt), rng.standard_normal(3 * n),
                               rng.random(n), *self.logk_range, self._axis_state[kernels.CS_FRIC])
        return out

    def mean(self, X, dt, u=None):
        return X                     # random walks: the mean parameter stays where it is

    def output(self, X, u=None):
        X = np.ascontiguousarray(X, dtype=float)
        flat = X.reshape(-1, self.dim, 4)
        out = np.empty(flat.shape[:2])
        kernels.contact_output(flat, np.asarray(self._u(u), dtype=float) - self.lag * self._v, self.eps,
                               self.f_max, self._fr, out)
        return out.reshape(X.shape[:-1])

    def loglik(self, X, y, u=None):
        lw = np.zeros(X.shape[:2])
        kernels.contact_loglik(np.ascontiguousarray(X), y, self._ueff, lw, self._obs, self.eps, self.f_max,
                               self._fr, self._minres)
        return lw

    def _commit(self, X, y):
        """|f_n| at this sample, then commit a learned side after commit_n consecutive samples beyond
        3 sd of one sign (from then on the axis's side is fixed, all particles take it, it never flips);
        returns how many axes no particle explains within 3 sd (kernel: _kernels.contact_commit)."""
        return kernels.contact_commit(X, y, self._axis_state, self._scalar_state, self._consts)

    def rescue(self, rng, X, y, u):
        """Sensor resetting: on axes where no particle explains y within 3 sd -- on a hinge axis whose
        side is fixed or committed, while the particles hold it in free space, for `rescue_n`
        consecutive samples; elsewhere at once (in a contact they hold, the wall is to be found again;
        a level axis sees its level in every sample; a side still learned has its first contact) --
        replace a fraction `inject` of the particles by hypotheses that fit (u, y) exactly: on a
        learned axis half a hinge (side from the sign of y, k from its prior, c = u - side * |y| / k)
        and half a level (side 0, b = y);
        on a fixed hinge axis only hinges of its side, and only if y pushes the right way; on a level
        axis a level.  Returns the axes touched (a heuristic mixture proposal; inject=0 turns it off).
        The bookkeeping before it (_commit) already ran in the fused PF step when SC_NBAD >= 0.
        In free space by a known wall, not on one unexplained sample: a noise spike there planted walls
        where the probe stood, which it pressed into on its way back (docs/predict.md: the contact
        families' stiff walls)."""
        sc = self._scalar_state
        nbad = int(sc[kernels.SC_NBAD])
        sc[kernels.SC_NBAD] = -1.0
        if nbad < 0:
            nbad = self._commit(X, y)
        unexplained = self._unexplained
        if nbad == 0:
            unexplained[:] = 0
            return _NOAXES
        np.copyto(unexplained, np.where(self._bad != 0, unexplained + 1, 0))
        m = int(math.ceil(self.inject * X.shape[0]))
        if m == 0:
            return _NOAXES
        touched = []
        wall = (self._learn == 0) & (self._fixed != 0)      # a hinge axis whose side is known
        waiting = wall & (self._bad != 0) & (unexplained < self.rescue_n)
        if waiting.any():                                   # in a contact the particles hold: at once
            pressing = np.median(np.abs(self.output(X, u)), axis=0) > 3 * math.sqrt(self.obs_var)
            unexplained[waiting & pressing] = self.rescue_n
        for a in np.flatnonzero(unexplained >= np.where(wall, self.rescue_n, 1)):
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
            X[rows, a, 3] = np.where(side == 0.0, ya + (np.abs(X[rows, a, 2]) * self._fr[a] if self._fric[a] else 0.0),
                                     0.0)
            touched.append(a)
        return np.asarray(touched, dtype=np.intp)
