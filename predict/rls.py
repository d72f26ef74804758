"""An input-aware baseline for the contact PF: a recursive-least-squares hinge fit.

Per axis the force is a hinge of the known input u: f = a + b u where the
contact is (the side where f has the sign of the forces seen in contact), a
level elsewhere. The samples beyond 6 noise sds are "in contact"; on those a
recursive least squares with forgetting (λ per sample) tracks (a, b); the others
update the free-space level. The prediction at time t is the hinge at the
input u(t) given then — no dynamics, no particles: what the PF's input-aware
model must beat to be worth its cost. It needs no sign convention (b's sign is
learned) and no stiffness prior.
"""
from __future__ import annotations

import numpy as np

from .base import Predictor
from .metrics import WindowNoiseSd


#: Diffs before the noise sd is first estimated.
NOISE_MIN = 20


class HingeRLS(Predictor):
    kind = "rls"

    def __init__(self, dim: int = 1, forgetting: float = 0.999, noise_window: int = 200, min_contact: int = 20):
        if not 0 < forgetting <= 1:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting}")
        self.lam, self.noise_window, self.min_contact = float(forgetting), int(noise_window), int(min_contact)
        super().__init__(dim)

    def _reset_state(self):
        d = self.dim
        self._theta = np.zeros((d, 2))                      # (a, b) per axis
        self._P = np.tile(np.eye(2) * 1e6, (d, 1, 1))
        self._n_contact = np.zeros(d, dtype=int)
        self._contact_sign = np.zeros(d)                    # running sum of contact forces' signs
        self._level = np.zeros(d)
        self._peak = np.zeros(d)
        self._diffs = WindowNoiseSd(d, self.noise_window)  # |y_k - y_k-1|, for the noise sd
        self._last_y = None

    def _observe_checked(self, t, y, u, arrival=None) -> bool:
        if self.last_sample_time is not None and t <= self.last_sample_time:
            self._counts["out_of_order" if t < self.last_sample_time else "duplicates"] += 1
            return False
        if u is None:
            raise ValueError("the RLS hinge needs the input u with every sample (the receiver's position)")
        self.last_sample_time = t
        self._last_u = u
        self._counts["observed"] += 1
        if self._last_y is not None:
            self._diffs.add(np.abs(y - self._last_y).tolist())
        else:
            self._level = y.copy()                      # the free-space level starts at the first sample
        self._last_y = y.copy()
        sigma = self._diffs.sd() if len(self._diffs) >= NOISE_MIN else None
        for a, (ya, ua) in enumerate(zip(y.tolist(), u.tolist())):     # Python floats: 3 axes, no numpy calls
            if sigma is not None and abs(ya) > 6 * sigma[a]:
                self._rls(a, ua, ya)
                self._n_contact[a] += 1
                self._contact_sign[a] += (ya > 0) - (ya < 0)
                self._peak[a] = max(self._peak[a], abs(ya))
            else:
                self._level[a] += 0.02 * (ya - self._level[a])
        return True

    def _rls(self, a: int, u: float, y: float) -> None:
        """One RLS step of axis ``a`` on regressor (1, u), in scalars: numpy's per-call cost on 2x2
        matrices was most of the step."""
        (p00, p01), (p10, p11) = self._P[a].tolist()
        px0, px1 = p00 + p01 * u, p10 + p11 * u
        den = self.lam + px0 + u * px1
        k0, k1 = px0 / den, px1 / den
        th0, th1 = self._theta[a].tolist()
        r = y - (th0 + th1 * u)
        self._theta[a] = (th0 + k0 * r, th1 + k1 * r)
        lam = self.lam
        self._P[a] = ((p00 - k0 * px0) / lam, (p01 - k0 * px1) / lam), ((p10 - k1 * px0) / lam, (p11 - k1 * px1) / lam)

    def predict(self, t, u=None) -> np.ndarray:
        """The hinge at the input u given now (the newest sample's input if none; NaN before any)."""
        if self.last_sample_time is None:
            return np.full(self.dim, np.nan)
        u = self._last_u if u is None else self._vec(u, "u")
        out = self._level.tolist()
        for a, (ua, (th0, th1)) in enumerate(zip(u.tolist(), self._theta.tolist())):
            if self._n_contact[a] >= self.min_contact:
                f = th0 + th1 * ua
                if f * self._contact_sign[a] > 0 and abs(f) > abs(out[a]):
                    cap = 1.5 * self._peak[a]
                    out[a] = min(max(f, -cap), cap)
        return np.array(out)

    def _diag(self) -> dict:
        return {"contact_samples": self._n_contact.tolist(), "theta": self._theta.tolist()}
