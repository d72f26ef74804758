"""Smoothing the arm's command across new motion samples.

Every predictor's estimate is continuous between samples but jumps when a new
(noisy, 50 Hz) sample arrives: the re-estimated velocity, extrapolated 60–130
ms ahead, moves the target by millimetres at once. Fed to an impedance
controller pressing on a wall, each jump is a force step (K × jump) that rings
the arm, so the force sent back, and every force prediction made from it,
chatters. The blender spreads each jump over ``blend`` seconds: at a new
sample the difference between the old and the new estimate is carried as an
offset that decays linearly to zero. It adds no lag to a smooth estimate, only
to the jumps. ``blend = 0`` passes the estimate through.
"""
from __future__ import annotations

import collections

import numpy as np

from predict.base import CatchingUp
from predict.defaults import MOTION as MOTION_MODEL_PARAMS
from predict.selfcal import REPLAY_DYNAMICS


class CommandBlender:
    def __init__(self, blend: float):
        if not (blend >= 0 and np.isfinite(blend)):
            raise ValueError(f"command blend must be a finite time ≥ 0 s, got {blend!r}")
        self.blend = float(blend)
        self.reset()

    def reset(self) -> None:
        self._offset = None
        self._since = 0.0
        self._last_out = None
        self._last_key = None

    def hold(self, command: np.ndarray) -> None:
        """The arm is being held at ``command`` (safe stop, no samples): blend from it on resuming."""
        self._last_out = command
        self._offset = None

    def __call__(self, now: float, estimate: np.ndarray, sample_key) -> np.ndarray:
        """The command at ``now`` for ``estimate``; ``sample_key`` changes when a new sample arrived."""
        if self.blend <= 0:
            return estimate
        if self._last_out is not None and sample_key != self._last_key:
            self._offset = self._last_out - estimate
            self._since = now
        self._last_key = sample_key
        out = estimate
        if self._offset is not None:
            w = 1.0 - (now - self._since) / self.blend
            if w > 0:
                out = estimate + w * self._offset
            else:
                self._offset = None
        self._last_out = out
        return out


class CommandReplica:
    """The slave's arm command, reconstructed at the master (a Smith-predictor-style model).

    The force the master feels is the slave pressing its *command* into the
    environment, and that command is the slave's prediction from samples the
    master itself sent. So the master can rebuild it: it runs the slave's motion
    model (as a Kalman filter: the slave's PF and KF are 0.6-0.7 mm RMS apart on
    lee2010) and the same CommandBlender on its own sent samples, each one
    taken in once the estimated forward delay has passed. The contact PF then
    relates force to this command instead of the master's own position, which
    differs from it by the whole of the slave's prediction error.

    ``delay`` is the forward-delay estimate in seconds, set by the caller
    (``delay = ...``); the slave's ``max_horizon`` hold is reproduced too.
    ``slave_predictor`` is the slave's predictor in charge: a PF is replayed as
    the Kalman filter, kf/ekf/hold as themselves. A self-calibrating slave
    announces each model its predictor adopts (``follow``): the replica then
    predicts with it, brought up to date on the samples it has taken in, as the
    slave's rebuilt filter is (a few per tick: ``following`` until then). Fitting the samples itself it would not follow:
    it takes them in at estimated delays, so its fits land at other times and
    can decide otherwise (live, a slave adopted q 0.09 while its replica kept
    the start).
    """

    def __init__(self, blend: float = 0.02, model_params: dict | None = None, max_horizon: float = 0.3,
                 delay: float = 0.0, slave_predictor: str = "pf"):
        kinds = {"pf": "kf", "kf": "kf", "ekf": "ekf", "hold": "hold"}
        if slave_predictor not in kinds:
            raise ValueError(f"slave predictor must be one of {list(kinds)}, got {slave_predictor!r}")
        self._kind = kinds[slave_predictor]
        self._start = dict(MOTION_MODEL_PARAMS if model_params is None else model_params)
        self._taken: collections.deque = collections.deque(maxlen=REPLAY_DYNAMICS)   # (t, values) taken in
        self.blender = CommandBlender(blend)
        self.max_horizon = float(max_horizon)
        self.delay = float(delay)
        self.reset()

    def _build(self, params: dict):
        from predict import make
        return make(self._kind, "motion", dim=4, **{**self._start, **params})

    def reset(self) -> None:
        """A new session: the start's model, nothing sent or taken in."""
        self.blender.reset()
        self._taken.clear()
        self._pending, self._i = [], 0    # (sample time, values) sent but not yet at the slave
        self.followed, self.followed_params = 0, {}     # the slave's announced model: its version, parameters
        self._predictor = self._build({})
        self._following = None          # CatchingUp: the followed model's filter, until it has seen _taken

    def follow(self, version: int, params: dict) -> bool:
        """The slave announced the model its predictor uses now (``version`` counts its fits adopted);
        a new one is adopted: True. Repeats and older versions (reordered datagrams) are ignored."""
        if version <= self.followed or self._kind == "hold":
            return False
        self._following = CatchingUp(self._build(params), self._taken)
        self.followed, self.followed_params = version, dict(params)
        return True

    @property
    def following(self) -> bool:
        """A followed model's filter is still catching up (the previous one predicts meanwhile)."""
        return self._following is not None

    def diagnostics(self) -> dict:
        return {"followed": self.followed, "fitted": dict(self.followed_params)}

    def sent(self, t: float, values) -> None:
        """A motion sample the master sent at (sample time) ``t``."""
        self._pending.append((float(t), np.array(values, dtype=float)))

    def command(self, now: float) -> np.ndarray | None:
        """The slave's command at ``now`` as far as the master can tell; None before any sample is in."""
        pending, i = self._pending, self._i
        while i < len(pending) and pending[i][0] + self.delay <= now:
            if self._predictor.observe(*pending[i], arrival=now):     # taken in now, as the slave takes it
                self._taken.append(pending[i])
                if self._following is not None:
                    self._following.add(*pending[i])
            i += 1
        if self._following is not None and self._following.step():
            self._predictor, self._following = self._following.predictor, None
        if i > 1024:                    # keep the list short
            del pending[:i]
            i = 0
        self._i = i
        last = self._predictor.last_sample_time
        if last is None:
            return None
        horizon = min(now, last + self.max_horizon)
        return self.blender(now, self._predictor.predict(horizon), last)
