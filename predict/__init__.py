"""telepredict.predict: delay-compensating predictors (PF, KF, EKF, hold-last) behind one protocol.

    p = predict.make("pf", model="motion", particles=200, seed=1, dim=4)
    p.observe(sample_time, value, u=None); p.predict(now, u=None)
"""
from __future__ import annotations

import functools

from . import metrics, models
from .base import HoldLast, Predictor
from .kalman import ExtendedKalmanFilter, KalmanFilter
from .models import ContactModel, ForceModel, GammaNoise, GaussianNoise, Model, MotionModel, make_model
from .pf import ParticleFilter

FILTERS = ("pf", "kf", "ekf", "hold", "rls")
_PF_KEYS = ("resampler", "ess_threshold", "kld_min", "kld_max", "kld_epsilon", "kld_delta")


def make(kind: str, model="motion", particles=200, seed=0, dim=1, calibrate: bool | str = False,
         start: dict | None = None, **params) -> Predictor:
    """A predictor by kind; params go to the model, except the PF's resampling/KLD options.

    ``calibrate=True`` wraps it in predict.selfcal.SelfCalibrating: the model's parameters are then
    learned from the stream as it arrives (those given here stay fixed; ``start`` ones are the first
    guess a fit replaces); ``calibrate="background"`` has each refit (fit, decision, rebuilt filter)
    made in a child process and adopted when done (live loops)."""
    if calibrate not in (False, True, "background"):
        raise ValueError(f"calibrate must be False, True or 'background', got {calibrate!r}")
    if calibrate and kind not in ("hold", "rls"):
        from .selfcal import SelfCalibrating
        build = functools.partial(make, kind, model, particles, seed, dim)    # picklable: the fitting process rebuilds
        return SelfCalibrating(build, model, dim,
                               fixed=params, start=start, background=calibrate == "background")
    if kind not in FILTERS:
        raise ValueError(f"unknown filter {kind!r}; choose one of {list(FILTERS)}")
    pf_opts = {k: params.pop(k) for k in _PF_KEYS if k in params}
    if pf_opts and kind != "pf":
        raise ValueError(f"options {sorted(pf_opts)} apply to 'pf' only")
    if kind == "hold":
        return HoldLast(dim=model.dim if isinstance(model, Model) else dim)
    if kind == "rls":
        if model != "contact":
            raise ValueError("the RLS hinge ('rls') is the contact model's input-aware baseline: use model='contact'")
        from .rls import HingeRLS
        return HingeRLS(dim=dim)
    m = make_model(model, dim=dim, **params)
    if kind == "pf":
        return ParticleFilter(m, particles=particles, seed=seed, **pf_opts)
    return (KalmanFilter if kind == "kf" else ExtendedKalmanFilter)(m, seed=seed)


def make_started(kind: str, model, params: dict, calibrate: bool | str = False, **kw) -> Predictor:
    """make() with model ``params`` that are the start a fit replaces when calibrating, else fixed."""
    return (make(kind, model, calibrate=calibrate, start=params, **kw) if calibrate
            else make(kind, model, **params, **kw))


__all__ = ["make", "make_started", "metrics", "models", "Predictor", "ParticleFilter", "KalmanFilter", "ExtendedKalmanFilter",
           "HoldLast", "GammaNoise", "GaussianNoise", "Model", "MotionModel", "ForceModel", "ContactModel", "FILTERS"]
