"""The filters' fast paths: one fused numba call per observe and per predict, chosen by model class.

At N=200 a PF observe through the model methods is ~17 numpy calls of overhead; for the built-in
models the functions below run it (and the EKF's) as one kernel call (_kernels.py) on the model's
own parameters.  The tests check that both paths give the same numbers.  The registries are keyed
by exact class, not by isinstance: a subclass that changes the equations must not silently inherit
its parent's kernel (register it here if it keeps them).
"""
from __future__ import annotations

from typing import Callable, NamedTuple

from . import _kernels as kernels
from .models import ContactModel, ForceModel, MotionModel


class PFFast(NamedTuple):
    """step(model, rng, X, logw, w, ess, dt, y, u, ess_threshold, buf, idx) -> the number of axes whose ESS
    fell below the threshold (resampled in place when buf is non-empty), -1 if the weights degenerated;
    predict(model, X, w, tau, u, out): out = the weighted mean output at tau after the last sample."""

    step: Callable
    predict: Callable


class EKFFast(NamedTuple):
    """step(model, x, P, dt, y, u): predict and update in place; predict(model, x, tau, u, out)."""

    step: Callable
    predict: Callable


# ----------------------------------------------------------------- motion and force: (p, v), hinge output
def _cv_pf_step(m, rng, X, lw, w, ess, dt, y, u, thr, buf, idx):
    L = m._mats(dt)[2]
    if m.optimal_proposal:
        return kernels.cv_optimal_pf_step(rng.state, X, lw, w, ess, y, L, m._obs, m.proposal_var, thr, buf, idx)
    J = m._jumps(rng.gen, dt, X.shape[0] * m.dim)
    return kernels.cv_pf_step(rng.state, X, lw, w, ess, dt, y, L, J, m._obs, m._sgn, m._hg, m.eps, thr, buf, idx)


def _cv_pf_predict(m, X, w, tau, u, out):
    lmean = 0.0 if m.state_noise is None else m._levy_mean(tau)         # skips a call per predict
    kernels.cv_predict(X, w, m._gain(tau)[0], lmean, m._sgn, m._hg, m.eps, out)


def _cv_ekf_step(m, x, P, dt, y, u):
    F, Q = m._mats(dt)[:2]
    kernels.ekf2_step(x, P, F[0, 1], F[1, 1], Q[0, 0], Q[0, 1], Q[1, 1], y, m._levy_mean(dt), m.obs_var,
                      m.obs_mean, m._sgn, m._hg, m.eps, m._lo)


def _cv_ekf_predict(m, x, tau, u, out):
    lmean = 0.0 if m.state_noise is None else m._levy_mean(tau)
    kernels.ekf2_predict(x, m._gain(tau)[0], lmean, m._sgn, m._hg, m.eps, out)


# ----------------------------------------------------------------- contact
def _contact_pf_step(m, rng, X, lw, w, ess, dt, y, u, thr, buf, idx):
    """Also the model's per-sample bookkeeping, including the side commit that rescue() then skips."""
    return kernels.contact_observe(rng.state, X, lw, w, ess, dt, y, m._uvec(u), m._axis_state, m._scalar_state,
                                   m._consts, m._obs, thr, buf, idx)


def _contact_pf_predict(m, X, w, tau, u, out):
    """Also predicts the input's velocity and the friction term (the model-method path keeps the last sample's)."""
    kernels.contact_predict(X, w, m._uvec(u), tau, m._axis_state, m._scalar_state, m._consts, out)


_CV_PF = PFFast(_cv_pf_step, _cv_pf_predict)
_CV_EKF = EKFFast(_cv_ekf_step, _cv_ekf_predict)

#: model class -> the particle filter's fused observe/predict
PF_FAST: dict[type, PFFast] = {MotionModel: _CV_PF, ForceModel: _CV_PF,
                               ContactModel: PFFast(_contact_pf_step, _contact_pf_predict)}
#: model class -> the (extended) Kalman filter's fused observe/predict
EKF_FAST: dict[type, EKFFast] = {MotionModel: _CV_EKF, ForceModel: _CV_EKF}
