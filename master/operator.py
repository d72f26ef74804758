"""Simulated operator: minimum-jerk reaching, physiological tremor, trace replay,
and an optional hand impedance so the rendered force pushes back on the hand.

Functional core: every model takes the time ``t`` (s) as an argument and reads no
clock; randomness comes from a seeded ``numpy.random.Generator``. Poses are device
space ``(x, y, z, roll)`` in m and rad. Models and equations: ``docs/master.md``.

- :class:`MinimumJerkPath` — Flash & Hogan (1985) point-to-point minimum jerk:
  each segment is the quintic ``p0 + (p1 - p0) s(u)``,
  ``s = 10 u^3 - 15 u^4 + 6 u^5``, ``u = (t - t0) / T`` (normalised time), so velocity and
  acceleration are zero at every waypoint (the hand stops at each one; no
  via-point blending).
- :class:`Tremor` — per translational axis a sum of K sinusoids, one frequency
  drawn uniformly in each of K equal sub-bands of [8, 12] Hz, random phases;
  amplitudes scaled so the RMS over ``[0, duration]`` equals the drawn RMS.
- :class:`TraceReplay` — a CSV ``time,x,y,z,roll`` interpolated linearly.
- :class:`HandImpedance` — deviation ``e = x - x_d`` from the intended path obeys
  ``m e'' + b e' + k e = F_ext`` (exact zero-order-hold discretisation).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.linalg import expm      # here, not at the first discretisation: importing it takes 0.7 s, which
                                   # the live loop's first tick spent

from master.scenario import TRACE_HEADER, HandSpec, Scenario, TremorSpec, Waypoint, read_trace_csv

__all__ = ["MinimumJerkPath", "Tremor", "TraceReplay", "HandImpedance", "Operator",
           "min_jerk", "operator_rng"]

#: Salt mixed into the run seed for the operator's generator (independent streams).
_RNG_SALT = 0x0DE7A7


def operator_rng(seed: int) -> np.random.Generator:
    """The operator's generator for a run ``seed`` (independent of other components)."""
    return np.random.default_rng([int(seed), _RNG_SALT])


def min_jerk(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normalised minimum-jerk profile: s, ds/du, d2s/du2 for normalised time u in [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    u2 = u * u
    s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u2 * (1.0 - u) ** 2
    dds = 60.0 * u * (1.0 + u * (-3.0 + 2.0 * u))
    return s, ds, dds


class MinimumJerkPath:
    """Point-to-point minimum-jerk motion through waypoints (device space).

    The path starts at ``start``, holds ``initial_hold`` s, then for each waypoint
    moves there in ``move`` s (a quintic, zero velocity/acceleration at both ends)
    and dwells ``hold`` s. With ``repeat`` the waypoint list is replayed cyclically
    until ``duration``; afterwards (and before t = 0) the pose is held.
    """

    def __init__(self, start, waypoints: tuple[Waypoint, ...] | list[Waypoint],
                 initial_hold: float = 0.0, repeat: bool = False, duration: float | None = None):
        if not waypoints:
            raise ValueError("MinimumJerkPath needs at least one waypoint")
        if repeat and duration is None:
            raise ValueError("MinimumJerkPath(repeat=True) needs a duration")
        p = np.asarray(start, dtype=float).reshape(4)
        t = float(initial_hold)
        t0s, Ts, p0s, p1s = [], [], [], []
        while True:
            for w in waypoints:
                if w.move <= 0 or w.hold < 0:
                    raise ValueError(f"waypoint {w}: move must be > 0 s and hold >= 0 s")
                q = np.asarray(w.pos, dtype=float).reshape(4)
                t0s.append(t); Ts.append(w.move); p0s.append(p); p1s.append(q)
                t += w.move + w.hold
                p = q
            if not repeat or t >= duration:  # type: ignore[operator]
                break
        self.start = np.asarray(start, dtype=float).reshape(4)
        self.t0 = np.array(t0s)
        self.T = np.array(Ts)
        self.p0 = np.array(p0s)
        self.p1 = np.array(p1s)
        self.end_time = t
        self.D = self.p1 - self.p0
        # per-tick evaluation works on floats: numpy's per-call cost dominates at (4,)
        self._t0_list, self._T_list = self.t0.tolist(), self.T.tolist()
        self._p0_list, self._D_list = self.p0.tolist(), self.D.tolist()

    def _locate(self, t: float) -> tuple[int, float]:
        """(segment, normalised time u in [0, 1]) at one time; segment -1 before the first."""
        i = bisect.bisect_right(self._t0_list, t) - 1
        if i < 0:
            return i, 0.0
        return i, min(max((t - self._t0_list[i]) / self._T_list[i], 0.0), 1.0)

    def _pose(self, i: int, u: float) -> list[float]:
        """The pose (4 floats) on segment ``i`` at normalised time ``u`` (from :meth:`_locate`)."""
        if i < 0:
            return self.start.tolist()
        s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
        return [p + d * s for p, d in zip(self._p0_list[i], self._D_list[i])]

    def _evaluate_scalar(self, t: float):
        i, u = self._locate(t)
        pos = np.array(self._pose(i, u))
        if i < 0:
            z = np.zeros(4)
            return pos, z, z.copy()
        T = self._T_list[i]
        ds = 30.0 * u * u * (1.0 - u) ** 2
        dds = 60.0 * u * (1.0 + u * (-3.0 + 2.0 * u))
        D = self.D[i]
        return pos, D * (ds / T), D * (dds / (T * T))

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration at ``t`` (scalar -> (4,), array -> (n, 4))."""
        if isinstance(t, (float, int)):
            return self._evaluate_scalar(float(t))
        ta = np.asarray(t, dtype=float)
        tt = np.atleast_1d(ta)
        # the last segment that has started (before the first: -1 -> hold start)
        i = np.searchsorted(self.t0, tt, side="right") - 1
        before = i < 0
        ic = np.maximum(i, 0)
        T = self.T[ic]
        u = (tt - self.t0[ic]) / T
        s, ds, dds = min_jerk(u)
        D = self.p1[ic] - self.p0[ic]
        pos = self.p0[ic] + D * s[:, None]
        vel = D * (ds / T)[:, None]
        acc = D * (dds / (T * T))[:, None]
        pos[before] = self.start
        vel[before] = 0.0
        acc[before] = 0.0
        if ta.ndim == 0:
            return pos[0], vel[0], acc[0]
        return pos, vel, acc

    def position(self, t):
        """Position only: (4,) for a scalar, (n, 4) for an array."""
        if isinstance(t, (float, int)):
            return np.array(self._pose(*self._locate(float(t))))
        return self.evaluate(t)[0]


class Tremor:
    """Physiological tremor, a deterministic function of ``t`` once drawn.

    x_a(t) = sum_k A_a sin(2 pi f_ak t + phi_ak) for the x, y, z axes (and roll when
    ``roll_rms`` > 0), f_ak ~ U(sub-band k of ``band``), phi_ak ~ U(0, 2 pi). The
    per-axis RMS r ~ U(rms_low, rms_high) is drawn once per operator; A_a is set so
    the RMS over [0, duration] sampled at 1 kHz equals r exactly (roll: roll_rms).
    """

    def __init__(self, spec: TremorSpec, duration: float, rng: np.random.Generator):
        lo, hi = spec.band
        K = int(spec.components)
        edges = np.linspace(lo, hi, K + 1)
        self.rms = float(rng.uniform(spec.rms[0], spec.rms[1])) if spec.rms[1] > spec.rms[0] \
            else float(spec.rms[0])
        self.freq = edges[:-1] + rng.random((4, K)) * (edges[1:] - edges[:-1])   # (4, K) Hz
        self.phase = rng.uniform(0.0, 2.0 * math.pi, (4, K))
        self.amp = np.zeros(4)
        target = np.array([self.rms, self.rms, self.rms, spec.roll_rms])
        grid = np.arange(0.0, max(duration, 1.0), 1e-3)
        unit = self._raw(grid, np.ones(4))
        got = np.sqrt(np.mean(unit ** 2, axis=0))
        self.amp = np.where(got > 0, target / np.where(got > 0, got, 1.0), 0.0)
        self.spec = spec
        self._w = 2.0 * math.pi * self.freq

    def _raw(self, t: np.ndarray, amp: np.ndarray) -> np.ndarray:
        arg = 2.0 * math.pi * self.freq[None, :, :] * t[:, None, None] + self.phase[None]
        return amp[None, :] * np.sin(arg).sum(axis=2)

    def offset(self, t):
        """Tremor displacement at ``t``: (4,) for a scalar, (n, 4) for an array."""
        if isinstance(t, (float, int)):
            return self.amp * np.sin(self._w * t + self.phase).sum(axis=1)
        ta = np.asarray(t, dtype=float)
        out = self._raw(np.atleast_1d(ta), self.amp)
        return out[0] if ta.ndim == 0 else out


class TraceReplay:
    """A recorded device-space trace, linearly interpolated; held before/after."""

    HEADER = TRACE_HEADER

    def __init__(self, time: np.ndarray, pose: np.ndarray, source: str = "<array>"):
        self.time = np.asarray(time, dtype=float)
        self.pose = np.asarray(pose, dtype=float)
        self.source = source
        if self.time.ndim != 1 or self.pose.shape != (self.time.size, 4) or self.time.size < 2:
            raise ValueError(f"{source}: a trace needs >= 2 rows of time and (x, y, z, roll)")
        if np.any(np.diff(self.time) <= 0):
            raise ValueError(f"{source}: time must be strictly increasing")

    @classmethod
    def from_csv(cls, path: str | Path) -> "TraceReplay":
        """Read ``time,x,y,z,roll`` (s, m, m, m, rad). ValueError naming file and line."""
        path = Path(path)
        a = np.array(read_trace_csv(path))
        return cls(a[:, 0], a[:, 1:], str(path))

    @property
    def duration(self) -> float:
        return float(self.time[-1])

    def position(self, t):
        ta = np.asarray(t, dtype=float)
        tt = np.atleast_1d(ta)
        out = np.stack([np.interp(tt, self.time, self.pose[:, j]) for j in range(4)], axis=1)
        return out[0] if ta.ndim == 0 else out

    def evaluate(self, t):
        """Position, piecewise-constant velocity, zero acceleration (linear interpolation)."""
        ta = np.asarray(t, dtype=float)
        tt = np.atleast_1d(ta)
        pos = self.position(tt)
        slope = np.diff(self.pose, axis=0) / np.diff(self.time)[:, None]
        i = np.searchsorted(self.time, tt, side="right") - 1
        inside = (i >= 0) & (i < self.time.size - 1)
        vel = np.zeros_like(pos)
        vel[inside] = slope[i[inside]]
        acc = np.zeros_like(pos)
        if ta.ndim == 0:
            return pos[0], vel[0], acc[0]
        return pos, vel, acc


class HandImpedance:
    """The operator's arm as a mass-spring-damper around the intended path.

    With deviation ``e = x - x_d`` (x, y, z; the operator's feedforward makes the
    free hand follow x_d exactly), ``m e'' + b e' + k e = F_ext`` where F_ext is the
    force the device applies to the hand (N, device frame). Discretised exactly for
    a force held constant over ``dt`` (zero-order hold), so it is stable for any dt.
    Roll is not affected (the device renders no torque). A steady force F displaces
    the hand by F / k.
    """

    def __init__(self, mass: float = 1.0, stiffness: float = 400.0, damping: float = 28.0):
        if not (mass > 0 and stiffness > 0 and damping >= 0):
            raise ValueError("HandImpedance: mass > 0 kg, stiffness > 0 N/m, damping >= 0 N s/m")
        self.mass, self.stiffness, self.damping = float(mass), float(stiffness), float(damping)
        self._dt: float | None = None
        self._Ad = self._Bd = None
        self.reset()

    @classmethod
    def from_spec(cls, spec: HandSpec) -> "HandImpedance":
        return cls(spec.mass, spec.stiffness, spec.damping)

    def reset(self) -> None:
        self.e = np.zeros(3)      # deviation (m)
        self.ed = np.zeros(3)     # deviation rate (m/s)
        self.t: float | None = None

    def _discretise(self, dt: float) -> None:
        m, k, b = self.mass, self.stiffness, self.damping
        # augmented [[A, B], [0, 0]] gives Ad and Bd in one exponential
        M = np.zeros((3, 3))
        M[0, 1] = 1.0
        M[1, 0], M[1, 1], M[1, 2] = -k / m, -b / m, 1.0 / m
        E = expm(M * dt)
        self._Ad, self._Bd, self._dt = E[:2, :2], E[:2, 2], dt
        self._Ad_f, self._Bd_f = self._Ad.tolist(), self._Bd.tolist()

    def propagate(self, e, ed, dt: float, external_force) -> tuple[np.ndarray, np.ndarray]:
        """The deviation and its rate ``dt`` s later under a force held over ``dt``: a pure function
        of its arguments (the object only caches the discretisation for ``dt``)."""
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"HandImpedance.step: dt must be a finite number > 0 s, got {dt}")
        f = np.asarray(external_force, dtype=float).reshape(-1)
        if f.shape != (3,):
            raise ValueError(f"HandImpedance.step: external_force must have 3 components (N), got {f.shape}")
        if not math.isfinite(f[0] + f[1] + f[2]):
            f = np.zeros(3)
        if self._dt != dt:
            self._discretise(dt)
        (a00, a01), (a10, a11) = self._Ad_f
        b0, b1 = self._Bd_f
        return a00 * e + a01 * ed + b0 * f, a10 * e + a11 * ed + b1 * f

    def step(self, t: float, dt: float, intended_pos, external_force, steps: int = 1) -> np.ndarray:
        """Advance ``steps`` x ``dt`` s under ``external_force`` (3,) N held throughout; return the hand pose (4,)."""
        for _ in range(max(1, int(steps))):
            self.e, self.ed = self.propagate(self.e, self.ed, dt, external_force)
        self.t = t
        pos = np.array(intended_pos, dtype=float).reshape(4)
        pos[:3] += self.e
        return pos

    @property
    def natural_frequency(self) -> float:
        """omega_n = sqrt(k / m), rad/s."""
        return math.sqrt(self.stiffness / self.mass)

    @property
    def damping_ratio(self) -> float:
        """zeta = b / (2 sqrt(k m))."""
        return self.damping / (2.0 * math.sqrt(self.stiffness * self.mass))


class _GridTable:
    """Rows of a function evaluated a block at a time at t = k dt, for the times on that grid."""

    __slots__ = ("dt", "block", "k0", "rows")

    def __init__(self, dt: float, block: int):
        self.dt, self.block, self.k0, self.rows = dt, block, 0, None

    def lookup(self, t: float, evaluate):
        """evaluate(t)'s row (a tuple of rows if evaluate returns a tuple) when t is on the grid, else
        None; ``evaluate(ts)`` fills the block holding t."""
        x = t / self.dt
        if not math.isfinite(x):
            return None
        k = round(x)
        if k < 0 or k * self.dt != t:
            return None
        if self.rows is None or not self.k0 <= k < self.k0 + self.block:
            self.k0 = k - k % self.block
            self.rows = evaluate(np.arange(self.k0, self.k0 + self.block) * self.dt)
        i = k - self.k0
        if isinstance(self.rows, tuple):
            return tuple(r[i].copy() for r in self.rows)
        return self.rows[i].copy()


@dataclass
class Operator:
    """A simulated operator: a path (min-jerk or trace) + tremor (+ hand impedance)."""

    path: MinimumJerkPath | TraceReplay
    tremor: Tremor | None
    hand: HandImpedance | None
    duration: float
    seed: int = 0
    #: position rows on the tabulate() grid; see there
    _table: "_GridTable | None" = field(default=None, init=False, repr=False, compare=False)
    #: the same for (intended, tremor) rows, which step() reads (the closed loop)
    _parts: "_GridTable | None" = field(default=None, init=False, repr=False, compare=False)

    @classmethod
    def from_scenario(cls, sc: Scenario, seed: int | None = None, hand: bool | None = None) -> "Operator":
        """Build from a scenario; ``seed`` defaults to the scenario's ``seed``; ``hand`` (default: the
        scenario's ``[operator.hand] enabled``) gives the operator the scenario's hand impedance."""
        seed = sc.seed if seed is None else int(seed)
        rng = operator_rng(seed)
        o = sc.operator
        path: MinimumJerkPath | TraceReplay
        if o.trace is not None:
            path = TraceReplay.from_csv(o.trace)
        else:
            path = MinimumJerkPath(o.start, o.waypoints, o.initial_hold, o.repeat, sc.duration)
        tremor = Tremor(o.tremor, sc.duration, rng) if o.tremor.enabled else None
        with_hand = o.hand.enabled if hand is None else bool(hand)
        return cls(path, tremor, HandImpedance.from_spec(o.hand) if with_hand else None, sc.duration, seed)

    def intended(self, t):
        """The intended (tremor-free) pose at ``t``: (4,) or (n, 4)."""
        return self.path.position(t)

    def velocity(self, t):
        return self.path.evaluate(t)[1]

    def acceleration(self, t):
        return self.path.evaluate(t)[2]

    def tremor_offset(self, t):
        if self.tremor is None:
            return np.zeros(np.shape(t) + (4,))
        return self.tremor.offset(t)

    def position(self, t):
        """Hand pose without interaction: intended(t) + tremor(t). (4,) or (n, 4)."""
        if self._table is not None and isinstance(t, (float, int)):
            row = self._table.lookup(t, self.position)
            if row is not None:
                return row
        return self.intended(t) + self.tremor_offset(t)

    def tabulate(self, dt: float, block: int = 1024) -> None:
        """Serve position(t) at the times t = k dt (k = 0, 1, ...) from blocks of ``block``
        times evaluated at once by the array path.

        A loop ticking on that grid (the offline driver) then pays one vectorised
        evaluation per block instead of a dozen numpy calls on (4,) arrays per tick. The
        array path does the same arithmetic element by element, so the values are the
        same; any other time is evaluated as before.
        """
        if not (dt > 0 and math.isfinite(dt)) or int(block) < 1:
            raise ValueError(f"Operator.tabulate: need dt > 0 s and block >= 1, got {dt}, {block}")
        self._table = _GridTable(float(dt), int(block))
        self._parts = _GridTable(float(dt), int(block))

    def _intent_rows(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.intended(ts), self.tremor_offset(ts)

    def intent(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(intended path, tremor) at one time ``t``: the operator's intent is their sum."""
        if self._parts is not None and isinstance(t, (float, int)):
            parts = self._parts.lookup(t, self._intent_rows)
            if parts is not None:
                return parts
        return np.asarray(self.intended(t), dtype=float), np.asarray(self.tremor_offset(t), dtype=float)

    def step(self, t: float, dt: float, external_force=None, intent=None, steps: int = 1) -> np.ndarray:
        """Hand pose at ``t`` for the loop: with a hand impedance the force the device
        applies to the hand (N, device frame) over the last ``steps`` x ``dt`` displaces it;
        tremor is added after the arm dynamics (it is not low-passed by the arm).
        ``intent``: ``self.intent(t)`` when the caller has it already."""
        if self.hand is None or external_force is None:
            return np.asarray(self.position(t), dtype=float)
        intended, tremor = self.intent(t) if intent is None else intent
        return self.hand.step(t, dt, intended, external_force, steps) + tremor

    def reset(self) -> None:
        if self.hand is not None:
            self.hand.reset()
