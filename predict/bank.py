"""A bank of named predictors fed the same delayed stream.

Both ends of the teleoperator run one: the predictor in charge (its output
drives the arm or the hand) and the others in shadow on the identical
samples, so every run compares them. Seeds are derived per predictor from the
run's seed so adding a predictor does not change the others' random streams.
"""
from __future__ import annotations

import math
import sys
import zlib
from dataclasses import dataclass

import numpy as np

from . import make_started


def finite(values: np.ndarray) -> bool:
    """All entries finite; for the 3-4 values of a sample a Python loop beats numpy's reductions."""
    return all(map(math.isfinite, values.tolist()))


def component_seed(seed: int, name: str) -> int:
    """A stable 63-bit seed for one named component of a run seeded with ``seed``."""
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(name.encode())])
    return int(ss.generate_state(2, dtype=np.uint64)[0] >> np.uint64(1))


@dataclass(frozen=True)
class PredictorSpec:
    """What to build: ``predict.make(kind, model=model, ...)`` and whether it takes the input u."""

    kind: str
    model: str
    uses_input: bool = False


#: Signal-only predictors every stream runs.
SIGNAL_ONLY = ("pf", "kf", "ekf", "hold")


def standard_specs(model: str, with_contact: bool = False, only=None) -> dict[str, PredictorSpec]:
    """The paper's set (pf, kf, ekf, hold) on ``model``, plus the input-aware contact PF and its baseline.

    ``only`` keeps a subset (by name), e.g. to sweep particle counts without the baselines.
    """
    specs = {k: PredictorSpec(k, model) for k in SIGNAL_ONLY}
    if with_contact:        # the input-aware PF, and its input-aware baseline (a recursive-least-squares hinge)
        specs = {"pf_contact": PredictorSpec("pf", "contact", uses_input=True),
                 "rls_contact": PredictorSpec("rls", "contact", uses_input=True), **specs}
    if only is not None:
        unknown = set(only) - set(specs)
        if unknown:
            raise ValueError(f"unknown predictors {sorted(unknown)}; choose from {list(specs)}")
        specs = {k: v for k, v in specs.items() if k in only}
    return specs


def with_predictor(only, name: str):
    """A subset that always contains the predictor in charge (None = all)."""
    return None if only is None else tuple(dict.fromkeys((name, *only)))


class PredictorBank:
    """Named predictors observing one stream; ``predict_all`` gives each one's estimate."""

    def __init__(self, specs: dict[str, PredictorSpec], *, dim: int, particles=200, seed: int = 0,
                 model_params: dict | None = None, calibrate: bool | str = False):
        """``calibrate``: every filter learns its model's parameters from the stream, starting from
        ``model_params`` (predict/selfcal.py); otherwise ``model_params`` are used as they are."""
        self.specs = dict(specs)
        self.dim = dim
        self.predictors = {}
        for name, spec in self.specs.items():
            params = dict(model_params or {}).get(spec.model, {})
            opts = {"particles": particles} if spec.kind == "pf" else {}
            self.predictors[name] = make_started(spec.kind, spec.model, params, calibrate, dim=dim,
                                                 seed=component_seed(seed, name), **opts)
        # (name, predictor, takes u) once: the per-sample loops then do no lookups
        self._members = [(name, p, self.specs[name].uses_input) for name, p in self.predictors.items()]
        self._any_input = any(uses_input for _, _, uses_input in self._members)
        self.accepted = 0
        self.ignored = 0

    @property
    def names(self) -> list[str]:
        return list(self.predictors)

    @property
    def last_sample_time(self) -> float | None:
        return self._members[0][1].last_sample_time

    def observe(self, t: float, value, u=None, arrival: float | None = None) -> bool:
        """Feed one sample (sample time ``t``, arrived at ``arrival``) to every predictor; False if it
        was too old."""
        checked = self._members[0][1]._checked(t, value, u if self._any_input else None)   # once for all
        if checked is None:     # non-finite: each predictor counts it, or takes it if it ignores u
            ok = any([p.observe(t, value, u if uses_input else None, arrival) for _, p, uses_input in self._members])
        else:
            tt, y, uu = checked
            ok = False
            for _, p, uses_input in self._members:
                if p._observe_checked(tt, y, uu if uses_input else None, arrival):
                    ok = True
        if ok:
            self.accepted += 1
        else:
            self.ignored += 1
        return ok

    def predict_all(self, t: float, u=None) -> dict[str, np.ndarray]:
        return {name: p.predict(t, u if uses_input else None) for name, p, uses_input in self._members}

    def reset(self) -> None:
        for p in self.predictors.values():
            p.reset()

    def warm_up(self, value=None, u=None) -> None:
        """Exercise every code path once, then reset, and wait for the fitting process of background
        self-calibration (this bank's or another's in this process): JIT compilation and first-call
        costs happen here, before a 1 kHz loop starts, not on its first samples."""
        y = np.zeros(self.dim) if value is None else np.asarray(value, dtype=float)
        u0 = np.zeros(self.dim) if u is None else u
        # jumps of a unit make the weights degenerate, so resampling is compiled too
        for i, jump in enumerate((0.0, 1.0, -1.0, 0.5, 0.0, 2.0)):
            self.observe(i * 1e-3, y + jump, u=u0 + 0.1 * jump)
            self.predict_all(i * 1e-3 + 0.1, u=u0)
        self.reset()
        self.accepted = self.ignored = 0
        selfcal = sys.modules.get(f"{__package__}.selfcal")   # imported: something of this process calibrates
        if selfcal is not None:
            selfcal.wait_for_fitting()     # the fitting process ready (if one started), before the loop needs it

    def diagnostics(self, name: str) -> dict:
        return self.predictors[name].diagnostics()
