"""SCARA kinematics: Epson GX8-C452S-like R-R-P-R arm, closed-form FK / IK / Jacobian.

Frame (docs/contracts.md): base at the origin, x forward, y left, z up, metres.
Joint vector ``q = (q1, q2, z, q4)``:

- ``q1`` shoulder angle of link 1 from +x (rad), limits -62° ... +242°;
- ``q2`` elbow angle of link 2 relative to link 1 (rad), limits ±147.25°;
- ``z``  prismatic axis, *the tip height above the table* (m), stroke 0 ... 0.200 m
  (table at z = 0; the tip normally works at z = 0.05);
- ``q4`` wrist angle relative to link 2 (rad), limits ±360°.

Tip pose ``(x, y, z, roll)``: ``x = l1 cos q1 + l2 cos(q1+q2)``,
``y = l1 sin q1 + l2 sin(q1+q2)``, ``z = q[2]``, ``roll = q1 + q2 + q4`` (the
tool's yaw about +z in the world frame).

Elbow branches, seen from above (z towards the viewer): ``"right"`` is
``q2 >= 0`` (a right arm: the elbow lies to the right of the line from the base
to the tip), ``"left"`` is ``q2 < 0``.

Unreachable poses never give NaN: :meth:`Scara.solve` returns the joint vector
of the nearest reachable pose within the joint limits and flags it
(``clamped=True`` and a reason); :meth:`Scara.ik` returns just that ``q``.
Non-finite input raises ``ValueError``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Scara", "IKSolution"]

_TWO_PI = 2.0 * math.pi


def parse_pose(pose, what: str = "pose") -> tuple[float, float, float, float]:
    """(x, y, z, roll) as four finite floats, or a ValueError naming ``what``."""
    try:
        x, y, z, roll = pose
        x = float(x); y = float(y); z = float(z); roll = float(roll)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be 4 numbers (x, y, z, roll), got {pose!r}") from None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z) and math.isfinite(roll)):
        raise ValueError(f"{what} must be finite, got {(x, y, z, roll)}")
    return x, y, z, roll


@dataclass(frozen=True)
class IKSolution:
    """Result of :meth:`Scara.solve`.

    ``q``: joint vector (4,); ``pose``: ``fk(q)``, equal to the request unless
    clamped; ``clamped``: True if the request was outside reach or limits;
    ``reason``: "" or a comma-separated list of ``radius``, ``j1``, ``j2``, ``z``;
    ``elbow``: "right" or "left".
    """

    q: np.ndarray
    pose: np.ndarray
    clamped: bool
    reason: str
    elbow: str


@dataclass(frozen=True)
class Scara:
    """GX8-C452S-like SCARA geometry and joint limits (SI units, radians)."""

    l1: float = 0.200
    l2: float = 0.250
    q_min: tuple = (math.radians(-62.0), math.radians(-147.25), 0.0, math.radians(-360.0))
    q_max: tuple = (math.radians(242.0), math.radians(147.25), 0.200, math.radians(360.0))
    z_nominal: float = 0.05
    _c2_min: float = field(init=False, repr=False)
    _r_min: float = field(init=False, repr=False)

    def __post_init__(self):
        if not (self.l1 > 0 and self.l2 > 0):
            raise ValueError(f"link lengths must be positive, got {self.l1}, {self.l2}")
        for lo, hi in zip(self.q_min, self.q_max):
            if not lo < hi:
                raise ValueError(f"joint limits must satisfy min < max, got {self.q_min}, {self.q_max}")
        q2_abs = min(abs(self.q_min[1]), abs(self.q_max[1]), math.pi)
        object.__setattr__(self, "_c2_min", math.cos(q2_abs))
        object.__setattr__(self, "_r_min", math.sqrt(
            self.l1**2 + self.l2**2 + 2 * self.l1 * self.l2 * self._c2_min))

    # ------------------------------------------------------------------ reach
    @property
    def r_max(self) -> float:
        """Largest planar reach (m), arm stretched."""
        return self.l1 + self.l2

    @property
    def r_min(self) -> float:
        """Smallest planar reach (m) allowed by the J2 limit (0.1356 m here; 0.05 m geometric)."""
        return self._r_min

    def within_limits(self, q, tol: float = 1e-9) -> bool | np.ndarray:
        """True where every joint of ``q`` (shape (4,) or (N, 4)) is within its limits."""
        q = np.asarray(q, dtype=float)
        ok = (q >= np.asarray(self.q_min) - tol) & (q <= np.asarray(self.q_max) + tol)
        return ok.all(axis=-1)

    # ----------------------------------------------------------------- forward
    def fk(self, q) -> np.ndarray:
        """Tip pose ``(x, y, z, roll)`` of ``q``; ``q`` is (4,) or (N, 4), result has the same shape."""
        q = np.asarray(q, dtype=float)
        if q.shape[-1] != 4:
            raise ValueError(f"q must have 4 joints in its last axis, got shape {q.shape}")
        q1, q2, z, q4 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
        q12 = q1 + q2
        out = np.empty(q.shape)
        out[..., 0] = self.l1 * np.cos(q1) + self.l2 * np.cos(q12)
        out[..., 1] = self.l1 * np.sin(q1) + self.l2 * np.sin(q12)
        out[..., 2] = z
        out[..., 3] = q12 + q4
        return out

    def fk_xy(self, q1: float, q2: float) -> tuple[float, float]:
        """Scalar planar FK (math module; the fast path the world uses)."""
        q12 = q1 + q2
        return (self.l1 * math.cos(q1) + self.l2 * math.cos(q12),
                self.l1 * math.sin(q1) + self.l2 * math.sin(q12))

    def points(self, q) -> np.ndarray:
        """Base, elbow and tip as 3-D points, flattened to 9 floats (or (N, 9)).

        The planar links are drawn at the tip height ``z``: base ``(0, 0, z)``,
        elbow ``(l1 cos q1, l1 sin q1, z)``, tip ``(x, y, z)``.
        """
        q = np.asarray(q, dtype=float)
        tip = self.fk(q)
        q1, z = q[..., 0], q[..., 2]
        out = np.zeros(q.shape[:-1] + (9,))
        out[..., 2] = z
        out[..., 3] = self.l1 * np.cos(q1)
        out[..., 4] = self.l1 * np.sin(q1)
        out[..., 5] = z
        out[..., 6:9] = tip[..., 0:3]
        return out

    def jacobian(self, q) -> np.ndarray:
        """d(x, y, z, roll)/d(q1, q2, z, q4): (4, 4) for q of shape (4,), (N, 4, 4) for (N, 4)."""
        q = np.asarray(q, dtype=float)
        q1, q2 = q[..., 0], q[..., 1]
        q12 = q1 + q2
        s1, c1 = np.sin(q1), np.cos(q1)
        s12, c12 = np.sin(q12), np.cos(q12)
        J = np.zeros(q.shape[:-1] + (4, 4))
        J[..., 0, 0] = -self.l1 * s1 - self.l2 * s12
        J[..., 0, 1] = -self.l2 * s12
        J[..., 1, 0] = self.l1 * c1 + self.l2 * c12
        J[..., 1, 1] = self.l2 * c12
        J[..., 2, 2] = 1.0
        J[..., 3, 0] = 1.0
        J[..., 3, 1] = 1.0
        J[..., 3, 3] = 1.0
        return J

    # ----------------------------------------------------------------- inverse
    def ik(self, pose, elbow: str = "nearest", q_ref=None) -> np.ndarray:
        """Joint vector reaching ``pose`` (x, y, z, roll); (4,) or (N, 4).

        ``elbow``: ``"right"`` (q2 >= 0), ``"left"`` (q2 < 0) or ``"nearest"``:
        the branch closest to ``q_ref`` in (q1, q2), or without ``q_ref`` the
        branch with the larger margin to the J1/J2 limits. A branch that cannot
        reach the pose within J1 is only chosen if no branch can. The wrist
        ``q4 = roll - q1 - q2 + 2πk`` is taken nearest ``q_ref[3]`` (else nearest
        0) within ±360°, unless ``roll - q1 - q2`` itself is within the limits
        (then the roll is reproduced exactly, so a continuous roll command gives a
        continuous q4). Unreachable poses give the nearest reachable one (see
        :meth:`solve` for the flag).
        """
        pose = np.asarray(pose, dtype=float)
        if pose.ndim == 1:
            return self.solve(pose, elbow, q_ref).q
        if pose.ndim != 2 or pose.shape[1] != 4:
            raise ValueError(f"pose must have shape (4,) or (N, 4), got {pose.shape}")
        refs = [None] * len(pose) if q_ref is None else np.broadcast_to(np.asarray(q_ref, float), pose.shape)
        return np.array([self.solve(p, elbow, r).q for p, r in zip(pose, refs)]).reshape(pose.shape)

    def solve(self, pose, elbow: str = "nearest", q_ref=None) -> IKSolution:
        """Closed-form IK of one pose with the clamping flag; see :meth:`ik`."""
        q, clamped, reasons, branch = self._solve(pose, elbow, q_ref)
        return IKSolution(np.array(q), self.fk(np.array(q)), clamped, ",".join(reasons), branch)

    def _solve(self, pose, elbow="nearest", q_ref=None):
        """Scalar IK in the math module: returns (q tuple, clamped, reasons, branch)."""
        if elbow not in ("right", "left", "nearest"):
            raise ValueError(f"elbow must be 'right', 'left' or 'nearest', got {elbow!r}")
        x, y, z, roll = parse_pose(pose)
        if q_ref is not None:
            q_ref = [float(v) for v in q_ref]
            if len(q_ref) != 4 or not all(math.isfinite(v) for v in q_ref):
                raise ValueError(f"q_ref must be 4 finite joint values, got {q_ref!r}")
        reasons = []
        lo, hi = self.q_min, self.q_max
        l1, l2 = self.l1, self.l2

        # radial clamp into the annulus the J2 limit allows
        r = math.hypot(x, y)
        r_lo, r_hi = self._r_min, l1 + l2
        if r > r_hi or r < r_lo:
            reasons.append("radius")
            if r < 1e-12:
                ux, uy = 1.0, 0.0
            else:
                ux, uy = x / r, y / r
            r = min(max(r, r_lo), r_hi)
            xr, yr = r * ux, r * uy
        else:
            xr, yr = x, y
        c2 = (r * r - l1 * l1 - l2 * l2) / (2 * l1 * l2)
        c2 = min(max(c2, self._c2_min), 1.0)
        a2 = math.acos(c2)
        phi = math.atan2(yr, xr)

        branches = ("right", "left") if elbow == "nearest" else (elbow,)
        feasible = []
        for b in branches:
            q2 = a2 if b == "right" else -a2
            if b == "left" and q2 == 0.0:
                q2 = -0.0
            q1 = phi - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
            q1 = self._wrap_into(q1, lo[0], hi[0])
            if q1 is not None:
                feasible.append((b, q1, q2))

        if feasible:
            if len(feasible) == 1:
                b, q1, q2 = feasible[0]
            elif q_ref is not None:
                b, q1, q2 = min(feasible, key=lambda s: abs(s[1] - q_ref[0]) + abs(s[2] - q_ref[1]))
            else:
                b, q1, q2 = max(feasible, key=lambda s: self._margin(s[1], s[2]))
        else:
            # J1 dead zone: nearest reachable point with q1 at one of its limits
            reasons.append("j1")
            best = None
            for q1 in (lo[0], hi[0]):
                ex, ey = l1 * math.cos(q1), l1 * math.sin(q1)
                q12 = math.atan2(y - ey, x - ex)
                q2 = math.remainder(q12 - q1, _TWO_PI)
                q2_lo, q2_hi = lo[1], hi[1]
                if elbow == "right":
                    q2_lo = 0.0
                elif elbow == "left":
                    q2_hi = 0.0
                if q2 < q2_lo or q2 > q2_hi:
                    q2 = min(max(q2, q2_lo), q2_hi)
                tx, ty = self.fk_xy(q1, q2)
                d = math.hypot(tx - x, ty - y)
                if best is None or d < best[0]:
                    best = (d, q1, q2)
            _, q1, q2 = best
            b = "right" if q2 >= 0 else "left"

        if z < lo[2] or z > hi[2]:
            reasons.append("z")
            z = min(max(z, lo[2]), hi[2])

        q4 = self.wrist_target(roll, q1, q2, 0.0 if q_ref is None else q_ref[3])
        return (q1, q2, z, q4), bool(reasons), reasons, b

    def ik_branch(self, x: float, y: float, right: bool):
        """Scalar planar IK on one elbow branch, or None if (x, y) is outside the
        annulus or the branch would need J1 outside its limits. The world's fast path.
        """
        l1, l2 = self.l1, self.l2
        r2 = x * x + y * y
        if r2 > (l1 + l2) ** 2 or r2 < self._r_min * self._r_min:
            return None
        c2 = (r2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
        c2 = 1.0 if c2 > 1.0 else c2
        a2 = math.acos(c2)
        q2 = a2 if right else -a2
        q1 = math.atan2(y, x) - math.atan2(l2 * math.sin(q2), l1 + l2 * c2)
        q1 = self._wrap_into(q1, self.q_min[0], self.q_max[0])
        if q1 is None:
            return None
        return q1, q2

    @staticmethod
    def _wrap_into(a: float, lo: float, hi: float) -> float | None:
        """``a + 2πk`` inside [lo, hi] (nearest ``a`` if several), else None."""
        v = a + math.ceil((lo - a) / _TWO_PI) * _TWO_PI
        if v <= hi + 1e-12:
            return min(max(v, lo), hi)
        return None

    def _margin(self, q1: float, q2: float) -> float:
        """Smallest normalised distance of (q1, q2) to its limits (0 at a limit, 0.5 mid-range)."""
        lo, hi = self.q_min, self.q_max
        m1 = min(q1 - lo[0], hi[0] - q1) / (hi[0] - lo[0])
        m2 = min(q2 - lo[1], hi[1] - q2) / (hi[1] - lo[1])
        return min(m1, m2)

    def wrist_target(self, roll: float, q1: float, q2: float, q4_ref: float = 0.0) -> float:
        """q4 giving ``roll`` at (q1, q2): exactly ``roll - q1 - q2`` when that is within ±360°,
        else its 2π-representative nearest ``q4_ref`` (the same tool orientation)."""
        q4 = roll - q1 - q2
        if self.q_min[3] <= q4 <= self.q_max[3]:
            return q4
        q4 = q4_ref + math.remainder(q4 - q4_ref, _TWO_PI)
        if q4 > self.q_max[3]:
            q4 -= _TWO_PI
        elif q4 < self.q_min[3]:
            q4 += _TWO_PI
        return q4
