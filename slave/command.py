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

import numpy as np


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
