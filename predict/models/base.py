"""The model protocol the filters run on (array shapes: the package docstring)."""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

_NOAXES = np.empty(0, dtype=np.intp)


class Model:
    """Per-axis state-space model.

    Subclasses implement init, sample, mean, output (what a PF needs) and, to run under an
    EKF or KF, the Linearisable methods below.  loglik, the noise bookkeeping and the
    optional hooks (no-op defaults: a model overrides the ones it has) are shared.
    """

    name = "model"
    k = 1
    linear = False
    optimal_proposal = False     # the PF draws from the prior (MotionModel may offer p(x' | x, y))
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

    # -- optional hooks
    def for_ekf(self) -> "Model":
        """The model an EKF runs on for this stream (ForceModel smooths its hinge)."""
        return self

    def project(self, x):
        """EKF state constraint, applied to the updated mean: none."""
        return x

    def rescue(self, rng, X, y, u) -> np.ndarray:
        """PF hook after each observe: replace particles no hypothesis explains; returns the axes touched."""
        return _NOAXES

    def diagnostics(self) -> dict:
        """Model state worth reporting beside the filter's diagnostics."""
        return {}


@runtime_checkable
class Linearisable(Protocol):
    """What an EKF needs of a model beyond a PF's methods: a Gaussian prior and Jacobians."""

    def prior(self, y, u=None): ...

    def jac_f(self, x, dt, u=None): ...

    def cov_q(self, x, dt): ...

    def jac_h(self, x, u=None): ...
