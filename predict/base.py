"""The predictor protocol: sample-time ordering, counters and input checks, shared by all filters."""
from __future__ import annotations

import collections
import math

import numpy as np

_F64 = np.dtype(np.float64)
_isfinite = math.isfinite


class Predictor:
    """observe(sample_time, value, u) / predict(time, u) with late, lost and out-of-order samples.

    The state always refers to the newest sample time; an older or duplicate sample is
    counted and ignored so it cannot corrupt the state.  predict() never mutates it.
    """

    kind = "predictor"

    def __init__(self, dim: int):
        self.dim = int(dim)
        self._shape = (self.dim,)
        self.reset()

    def reset(self):
        self.last_sample_time: float | None = None
        self._last_u = None
        self._counts = {"observed": 0, "out_of_order": 0, "duplicates": 0, "nonfinite": 0}
        self._reset_state()

    def _vec(self, value, what):
        """value as a 1-D float64 array of length dim (no copy when it already is one)."""
        if type(value) is np.ndarray and value.dtype is _F64 and value.shape == self._shape:
            return value                                    # hot path: no conversion, no copy
        if self.dim == 1 and type(value) is float:          # hot path of 1-D loops
            return np.array((value,))
        a = np.asarray(value, dtype=float).reshape(-1)
        if a.shape[0] != self.dim:
            raise ValueError(f"{what} has {a.shape[0]} values, the predictor has dim={self.dim}")
        return a

    def observe(self, sample_time: float, value, u=None, arrival: float | None = None) -> bool:
        """Feed one sample stamped with its sampling time; False if ignored (old/duplicate/non-finite).
        ``arrival`` (when it came) matters only to a self-calibrating predictor (predict/selfcal.py)."""
        checked = self._checked(sample_time, value, u)
        if checked is None:
            self._counts["nonfinite"] += 1
            return False
        return self._observe_checked(*checked)

    def _checked(self, sample_time, value, u):
        """(t, y, u) converted for the filter, or None if any is non-finite.

        Split from observe() so a bank checks a sample once for all its predictors."""
        t = float(sample_time)
        y = self._vec(value, "value")
        uu = None if u is None else self._vec(u, "u")
        # sum() of the few values is finite iff all are (overflow of finite values falls back to the exact test)
        if not (_isfinite(t) and (_isfinite(sum(y.tolist())) or all(map(_isfinite, y.tolist())))
                and (uu is None or _isfinite(sum(uu.tolist())) or all(map(_isfinite, uu.tolist())))):
            return None
        return t, y, uu

    def _observe_checked(self, t: float, y: np.ndarray, uu, arrival: float | None = None) -> bool:
        """observe() of a sample that passed _checked() (``arrival``: see observe)."""
        last = self.last_sample_time
        if last is not None and t <= last:
            self._counts["duplicates" if t == last else "out_of_order"] += 1
            return False
        if last is None:
            self._first(t, y, uu)
        else:
            self._update(t - last, y, uu)
        self.last_sample_time = t
        self._last_u = uu
        self._counts["observed"] += 1
        return True

    def predict(self, time: float, u=None) -> np.ndarray:
        """Estimate of the true value at `time` (NaN before the first sample); state untouched."""
        last = self.last_sample_time
        if last is None:
            return np.full(self.dim, np.nan)
        uu = self._last_u if u is None else self._vec(u, "u")
        tau = float(time) - last
        return self._predict(0.0 if tau < 0.0 else tau, uu)     # = max(tau, 0.0), NaN kept

    def diagnostics(self) -> dict:
        d = dict(self._counts)
        d.update(n_particles=0, ess=float("nan"), resamples=0)
        d.update(self._diag())
        return d

    # subclass hooks
    def _reset_state(self): ...
    def _first(self, t, y, u): raise NotImplementedError
    def _update(self, dt, y, u): raise NotImplementedError
    def _predict(self, tau, u): raise NotImplementedError
    def _diag(self) -> dict: return {}


class HoldLast(Predictor):
    """No prediction: the newest sample by sample time (the baseline every figure shows)."""

    kind = "hold"

    def __init__(self, dim=1, **_ignored):
        super().__init__(dim)

    def _reset_state(self):
        self._y = None

    def _first(self, t, y, u):
        self._y = y.copy()

    def _update(self, dt, y, u):
        self._y = y.copy()

    def _predict(self, tau, u):
        return self._y.copy()


#: the samples a replacement filter observes per call to catch up (CatchingUp.step): a count, not a
#: time budget, so that a run in simulated time is the same on any machine; 4 PF steps are ~0.1-0.16 ms
CATCH_UP_SAMPLES = 4


class CatchingUp:
    """A rebuilt filter brought up to date a few samples per call before it replaces the one in use
    (self-calibration's new fit, the command replica's followed model): replaying hundreds of samples
    in one call would overrun a 1 kHz loop by milliseconds. The one in use keeps observing meanwhile;
    ``add`` queues each such sample for the replacement too."""

    def __init__(self, predictor: Predictor, samples=()):
        self.predictor = predictor
        self._queue = collections.deque(samples)      # (sample_time, value, u) still to observe

    def add(self, sample_time, value, u=None) -> None:
        self._queue.append((sample_time, value, u))

    def step(self) -> bool:
        """Observe up to CATCH_UP_SAMPLES queued samples (more than one: it gains on new arrivals);
        True once it has seen them all."""
        queue, observe = self._queue, self.predictor.observe
        for _ in range(min(CATCH_UP_SAMPLES, len(queue))):
            observe(*queue.popleft())
        return not queue
