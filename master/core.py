"""The master's functional core: operator and device in, motion out, force rendered.

Time is an argument (seconds on the master's clock); the live process
(master/__main__.py) and the offline driver (dashboards/runs/offline.py) both call
it. Each tick: the operator moves the device; every ``motion_period`` a pose
sample (true pose in slave coordinates + sensor noise) is due for sending;
every predictor estimates the slave's *current* contact force from the
delayed force samples — the input-aware ``pf_contact`` takes as its input u
the slave's arm command as the master rebuilds it from its own sent samples
(slave.command.CommandReplica; ``contact_input="position"``: the master's own
position) — and the render method (master/render/: ``pf`` renders the one in
charge, the default; ``none``, ``tdpa``, ``mmt``) gives the force on the hand,
within the device's limits.

The loop: closed (``[operator.hand] enabled``, ``MasterConfig.closed_loop``) the
force the device applied over the last tick pushes the operator's hand, a
mass-spring-damper about its intended path (master.operator.HandImpedance), and
:class:`LoopMetrics` scores the loop (the summary's ``closed_loop`` block); open
(lee2010, the paper's tables) the hand follows its path whatever is rendered.

Safety: when force samples stop arriving, the rendered force fades linearly to
zero (after ``stale_after``, over ``fade_time``: within 100 ms by default), so
a stale force is never rendered; it comes back as soon as samples do.
Measured for docs/safety.md: ``fade_latency_s`` (last force arrival -> rendered
force exactly zero), ``stale_rendered_max_n`` (largest force rendered later than
``stale_after + fade_time`` after the last arrival: must be 0), recoveries.

Bad values: non-finite or wrongly shaped samples are rejected (``rejected_values``),
forces above ``plausible_force`` (1 kN) as ``rejected_out_of_range``; the device
clamps the rest to its limits (7.9 N peak, 1.75 N continuous) and counts it
(``device`` counters in the summary).
"""
from __future__ import annotations

import bisect
import collections
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from predict.evaluation import StreamEvaluator
from netem.link.pacing import periods_since
from netem.link.stats import duration_stats as _stats
from master.device import DeviceMap, HapticDevice
from master.operator import Operator
from predict.bank import finite as _finite
from predict.bank import PredictorBank, component_seed, standard_specs, with_predictor as _with
from predict import defaults
from predict.models import NoiseStream
from predict.selfcal import dynamics_from_vector
from slave.command import CommandReplica
from master import render
from master.render.tdpa import PassivityObserver


FORCE_GROUPS = {"all": slice(0, 3), "x": slice(0, 1)}

#: Model parameters of the master's force predictors (calibrated: predict/defaults.py).
DEFAULT_MODEL_PARAMS = {"force": defaults.FORCE, "contact": defaults.CONTACT}

#: Force samples taken in per tick at most; more wait for the next ticks, in order. Each costs the bank
#: ~0.1-0.25 ms (six predictors and the evaluator), and the proxy's jitter releases several in one tick:
#: a 1 kHz loop's work then passed its period (lee2010 live: work p99 1.1-1.4 ms, 10-35 overruns in
#: 5,000 ticks). Offline, 1.3 % of ticks brought three or more (seed 200); a deferred sample is a
#: millisecond or two later into the predictors than it came.
TAKE_IN_PER_TICK = 2


class PositionHistory:
    """The master's own recent positions, to know u at a (past) force sample time.

    Python lists, not arrays: ``bisect`` and float arithmetic on rows of 3 cost a
    fraction of numpy's per-call overhead (this runs once per tick and per sample).
    """

    def __init__(self, dim: int = 3, keep: int = 4096):
        self.dim = dim
        self.keep = keep
        self.t: list[float] = []
        self.v: list[list[float]] = []

    def append(self, t: float, value) -> None:
        if len(self.t) == 2 * self.keep:        # keep the newest half
            del self.t[: self.keep], self.v[: self.keep]
        self.t.append(float(t))
        self.v.append(np.asarray(value, dtype=float).reshape(self.dim).tolist())

    def at(self, t: float) -> np.ndarray | None:
        """Linear interpolation at ``t``, clamped to the oldest/newest entry (None while empty)."""
        ts = self.t
        if not ts:
            return None
        if t >= ts[-1]:
            return np.array(self.v[-1])
        i = bisect.bisect_left(ts, t)
        if i <= 0:
            return np.array(self.v[0])
        t0, t1 = ts[i - 1], ts[i]
        w = (t - t0) / (t1 - t0)
        return np.array([a + w * (b - a) for a, b in zip(self.v[i - 1], self.v[i])])


class ForwardDelay:
    """The master's estimate of the forward (master -> slave) delay, for the command replica.

    The return delay of force samples is fresh, but it is the other direction; the
    slave's echo (carried by every force datagram: the forward delay of the newest
    motion sample it had) is the right direction but a round trip old and changes only
    at 50 Hz. So: a fast EMA of the return delays, plus the difference of slow EMAs
    (both per force sample) of the echoes and of the return delays.
    On lee2010, which shares one delay process between the directions, the difference
    is ~0 and the fresh return delay does the work; on asymmetric paths the difference
    carries the mean asymmetry -- where clocks are known to agree (the offline driver).
    Between live processes the link's clock offset rests on NTP's symmetric-path
    assumption, which puts half the asymmetry into each direction's measured delay, so
    there the two agree and the estimate is about RTT/2 (docs/link.md). Differences
    under ``deadband`` are left out: on lee2010 the slow difference is only noise and
    a ~1 ms bias (the newest sample at the slave is more often a fast one), and adding
    it made pf_contact worse (0.673 vs 0.656 x hold-last, seeds 100-105).
    """

    def __init__(self, fast: float = 0.05, slow: float = 0.001, deadband: float = 0.005):
        self.fast_w, self.slow_w, self.deadband = float(fast), float(slow), float(deadband)
        self.reset()

    def reset(self) -> None:
        self._fast = self._slow_back = self._slow_echo = None

    @staticmethod
    def _ema(old, x, w):
        return x if old is None else old + w * (x - old)

    def on_return(self, delay: float) -> None:
        self._fast = self._ema(self._fast, delay, self.fast_w)
        self._slow_back = self._ema(self._slow_back, delay, self.slow_w)

    def on_echo(self, forward: float) -> None:
        self._slow_echo = self._ema(self._slow_echo, forward, self.slow_w)

    @property
    def value(self) -> float | None:
        if self._fast is None:
            return self._slow_echo
        if self._slow_echo is None:
            return self._fast
        diff = self._slow_echo - self._slow_back
        return self._fast + math.copysign(max(0.0, abs(diff) - self.deadband), diff)


#: The rows of LoopMetrics' sums: every true force sample, those in contact, those in free space.
SCORED = ("all", "contact", "free")


@njit("void(f8[:], f8[:, :], f8[:], f8[:, :], f8, f8, f8[:, :])", cache=True)
def _add_felt(ts, rows, st, truths, dt, contact_threshold, sums):
    """Each truth (sample time ``st``) against what the hand felt then (the last tick at or before it,
    ``rows``: rendered force (3) | hand deviation (3)): sums[SCORED row] += (1, |force error|^2,
    |deviation|^2), and the largest |deviation| in [3]. Compiled with _add_lagged, for the same reason."""
    end = ts[ts.shape[0] - 1] + dt
    for b in range(st.shape[0]):
        i = np.searchsorted(ts, st[b] + 1e-9, side="right") - 1     # 1 ns: k dt + l dt may round below (k + l) dt
        if i < 0 or st[b] > end:
            continue
        e2 = d2 = t2 = 0.0
        for a in range(3):
            e = rows[i, a] - truths[b, a]
            e2 += e * e
            d2 += rows[i, 3 + a] * rows[i, 3 + a]
            t2 += truths[b, a] * truths[b, a]
        d = math.sqrt(d2)
        for k in (0, 1 if math.sqrt(t2) > contact_threshold else 2):
            sums[k, 0] += 1.0
            sums[k, 1] += e2
            sums[k, 2] += d2
            sums[k, 3] = max(sums[k, 3], d)


@njit("i8(f8[:], f8[:, :], f8[:], f8[:, :], i8[:], f8, f8, f8[:], f8[:, :], f8[:], f8[:])", cache=True)
def _add_lagged(ts, rows, st, truths, lag_steps, dt, lag_max, c_rt, c_r, c_rr, c_t):
    """The lag correlation's sums over the truths (sample times ``st``) whose whole lag window is in the
    ticks held (``ts``, increasing; ``rows[:, :3]`` the force the hand felt from each tick on): for
    each lag l the rendered force R at st + l dt (the last tick at or before it) adds R.truth to
    c_rt[l], R to c_r[l] and |R|^2 to c_rr[l]; c_t gets the truth and |truth|^2. Returns how many
    truths were added. On a regular run of ticks the lagged ticks are found by index arithmetic,
    where they are irregular (a late live loop) by search. Compiled: in numpy this was a ~0.5 ms
    spike on the 1 kHz loop every batch."""
    n, L = ts.shape[0], lag_steps.shape[0]
    span = (lag_steps[L - 1] - lag_steps[0]) * dt
    end = ts[n - 1] + dt
    idx = np.empty(L, dtype=np.int64)
    added = 0
    for b in range(st.shape[0]):
        s = st[b]
        if s + lag_max > end:
            continue
        i = np.searchsorted(ts, s + 1e-9, side="right") - 1     # 1 ns: k dt + l dt may round below (k + l) dt
        lo, hi = i + lag_steps[0], i + lag_steps[L - 1]
        if i >= 0 and lo >= 0 and hi < n and abs(ts[hi] - ts[lo] - span) < 0.5 * dt:
            for lag in range(L):
                idx[lag] = i + lag_steps[lag]
        else:
            inside = True
            for lag in range(L):
                q = s + lag_steps[lag] * dt
                if q < ts[0] or q > end:
                    inside = False
                    break
                idx[lag] = np.searchsorted(ts, q + 1e-9, side="right") - 1
            if not inside:
                continue
        t0, t1, t2 = truths[b, 0], truths[b, 1], truths[b, 2]
        for lag in range(L):
            k = idx[lag]
            r0, r1, r2 = rows[k, 0], rows[k, 1], rows[k, 2]
            c_rt[lag] += r0 * t0 + r1 * t1 + r2 * t2
            c_r[lag, 0] += r0
            c_r[lag, 1] += r1
            c_r[lag, 2] += r2
            c_rr[lag] += r0 * r0 + r1 * r1 + r2 * r2
        c_t[0] += t0
        c_t[1] += t1
        c_t[2] += t2
        c_t[3] += t0 * t0 + t1 * t1 + t2 * t2
        added += 1
    return added


class LoopMetrics:
    """The closed_loop figures of one run, online and in bounded memory (docs/master.md, "Closing the loop").

    Fed once per tick (``on_tick``: the force the device applied, device frame; the device
    position; the hand's deviation from the operator's intent; the intended path) and once per
    force sample that carries the slave's true force (``on_truth``, slave frame, at its sample
    time). The recent ticks are kept in a ring (``keep`` rows) so that each true force is
    compared with what the hand felt *at the same instant* -- as the truth arrives a delay
    later -- and, for the lag, at every offset in ``lags``:

    - force transparency: the rendered force (back in slave units, / force_scale) against the
      slave's true force at its sample time: RMSE over all samples, in contact (true |F| above
      ``contact_threshold``) and in free space; and the lag (s) at which their correlation is
      highest (Pearson, the three axes pooled around their own means), with that correlation;
    - hand deviation: |hand - intent| (mm) at the same instants, in contact and in free space;
    - the master port's energy: a passivity observer (master.render.tdpa) on the applied force
      and the encoder velocity: E = sum -F.v dT >= 0 while the port is passive;
    - sustained oscillation: in every dwell of the intended path (speed < ``dwell_speed``), after
      ``settle`` s, the standard deviation of the applied force (device frame, N) low-passed with
      a first-order ``lowpass`` s filter (16 Hz: the loop's oscillation, not a passivity
      controller's tick-to-tick chatter, which ``dwell_force_std_raw_n`` keeps); the largest over
      the dwells is ``dwell_force_std_n`` (dashboards/runs/stability.py's criterion).
    """

    def __init__(self, dt: float, force_scale: float = 1.0, *, contact_threshold: float = 0.1,
                 lags=(-0.5, 0.8), settle: float = 0.5, dwell_speed: float = 1e-3, lowpass: float = 0.01,
                 keep: int = 8192, batch: int = 32, corr_every: int = 5):
        self.dt, self.force_scale = float(dt), float(force_scale)
        self.contact_threshold, self.settle, self.dwell_speed = float(contact_threshold), float(settle), float(dwell_speed)
        self.lag_steps = np.arange(int(round(lags[0] / dt)), int(round(lags[1] / dt)) + 1)
        self.lag_max = float(self.lag_steps[-1] * dt)
        self.keep = max(int(keep), 4 * self.lag_steps.size)
        self.batch = int(batch)
        self._t = np.empty(2 * self.keep)
        self._rows = np.empty((2 * self.keep, 6))       # rendered force (slave frame) | deviation (m)
        self._n = 0
        self._pending: collections.deque = collections.deque()   # (sample time, true force) not yet scored
        self.corr_every = int(corr_every)
        self._truths = 0
        self.po = PassivityObserver(dt)
        self._x = None
        self._intended = None
        # transparency and deviation sums, one row per SCORED: [n, sum |r - t|^2, sum |dev|^2, max |dev|]
        self._sums = np.zeros((len(SCORED), 4))
        L = self.lag_steps.size
        self._c_n = 0
        self._c_rt, self._c_r, self._c_rr = np.zeros(L), np.zeros((L, 3)), np.zeros(L)
        self._c_t = np.zeros(4)                 # sum of the truths (3), sum of |truth|^2
        # dwells: the current one [start, n, sum F (3), sum |F|^2], the finished ones
        self._dwell = None
        self._dwell_start = None
        self.dwells: list[dict] = []
        self.dwell_count = 0
        self.max_dwell_std = 0.0
        self.max_dwell_std_raw = 0.0
        self.lowpass = float(lowpass)
        self._lp_a = -math.expm1(-self.dt / self.lowpass) if self.lowpass > 0 else 1.0
        self._lp = [0.0, 0.0, 0.0]

    # -- per tick -----------------------------------------------------------------------------
    def on_tick(self, now: float, applied, device_pos, deviation, intended) -> None:
        x = device_pos[:3]
        v = (0.0, 0.0, 0.0) if self._x is None else [(a - b) / self.dt for a, b in zip(x, self._x)]
        self._x = list(x)
        self.po.add(applied, v)
        if self._n == self._t.size:                      # keep the newest half
            k = self.keep
            self._t[:k], self._rows[:k] = self._t[-k:], self._rows[-k:]
            self._n = k
        n = self._n
        self._t[n] = now
        fs = self.force_scale
        self._rows[n] = (applied[0] / fs, applied[1] / fs, applied[2] / fs, deviation[0], deviation[1], deviation[2])
        self._n = n + 1
        self._track_dwell(now, applied, intended)
        if n % self.batch == 0 and self._pending:
            self._score(now)

    def _track_dwell(self, now, applied, intended) -> None:
        a, lp = self._lp_a, self._lp
        for i in range(3):
            lp[i] += a * (applied[i] - lp[i])
        ip = intended[:3]
        if self._intended is None:
            self._intended = list(ip)
            return
        speed = math.dist(ip, self._intended) / self.dt
        self._intended = list(ip)
        if speed >= self.dwell_speed:
            self._close_dwell()
            self._dwell_start = None
            return
        if self._dwell_start is None:
            self._dwell_start = now
        if now - self._dwell_start < self.settle:
            return
        d = self._dwell
        if d is None:     # [start, n, sum F_lp, sum |F_lp|^2, sum F, sum |F|^2]
            d = self._dwell = [now, 0, [0.0, 0.0, 0.0], 0.0, [0.0, 0.0, 0.0], 0.0]
        d[1] += 1
        for i in range(3):
            d[2][i] += lp[i]
            d[4][i] += applied[i]
        d[3] += lp[0] * lp[0] + lp[1] * lp[1] + lp[2] * lp[2]
        d[5] += applied[0] * applied[0] + applied[1] * applied[1] + applied[2] * applied[2]

    def _close_dwell(self) -> None:
        d, self._dwell = self._dwell, None
        if d is None or d[1] * self.dt < 0.2:
            return
        n = d[1]

        def std(sums, squares):
            mean = [c / n for c in sums]
            return mean, math.sqrt(max(0.0, squares / n - sum(m * m for m in mean)))

        mean, sd = std(d[2], d[3])
        _, sd_raw = std(d[4], d[5])
        self.dwell_count += 1
        self.max_dwell_std = max(self.max_dwell_std, sd)
        self.max_dwell_std_raw = max(self.max_dwell_std_raw, sd_raw)
        if len(self.dwells) < 32:
            self.dwells.append({"start_s": d[0], "duration_s": n * self.dt, "mean_force_n": math.hypot(*mean),
                                "force_std_n": sd, "force_std_raw_n": sd_raw})

    # -- per true force sample ----------------------------------------------------------------
    def on_truth(self, sample_time: float, truth) -> None:
        t = np.array(truth, dtype=float)
        if t.shape == (3,) and math.isfinite(t[0] + t[1] + t[2]):
            self._truths += 1
            self._pending.append((float(sample_time), t, self._truths % self.corr_every == 0))

    def _score(self, now: float, final: bool = False) -> None:
        """Score the pending truths whose lag window has passed (all of them when ``final``).

        The force the hand felt at a time t is the one applied at the last tick <= t (the device
        holds it until the next tick), so a skipped tick of the live loop is held, not lost.
        """
        pending, ready = self._pending, []
        while pending and (final or pending[0][0] + self.lag_max <= now):    # FIFO by arrival: nearly by time
            ready.append(pending.popleft())
        if not ready:
            return
        n = self._n
        if n == 0:
            return
        dt, ts = self.dt, self._t[:n]
        st = np.array([p[0] for p in ready])
        tr = np.array([p[1] for p in ready])
        corr = np.array([p[2] for p in ready])
        _add_felt(ts, self._rows, st, tr, dt, self.contact_threshold, self._sums)
        if np.any(corr):            # the lag statistics take every corr_every-th sample: plenty, 1/5 the cost
            self._c_n += _add_lagged(ts, self._rows, st[corr], tr[corr], self.lag_steps, dt, self.lag_max,
                                     self._c_rt, self._c_r, self._c_rr, self._c_t)

    # -- results ------------------------------------------------------------------------------
    def correlation(self) -> np.ndarray | None:
        """Pearson correlation of the rendered force at t + lag with the true force at t, per lag."""
        n = self._c_n
        if n < 2:
            return None
        cov = self._c_rt - (self._c_r @ self._c_t[:3]) / n
        var_r = self._c_rr - np.sum(self._c_r ** 2, axis=1) / n
        var_t = self._c_t[3] - float(self._c_t[:3] @ self._c_t[:3]) / n
        with np.errstate(invalid="ignore", divide="ignore"):
            c = cov / np.sqrt(var_r * var_t)
        return np.where(np.isfinite(c), c, np.nan)

    def summary(self) -> dict:
        self._score(math.inf, final=True)
        self._close_dwell()
        self._dwell_start = None
        out = {}
        for key, (n, e2, d2, dmax) in zip(SCORED, self._sums.tolist()):
            n = int(n)
            out[key] = {"n": n, "force_rmse_n": math.sqrt(e2 / n) if n else None,
                        "hand_deviation_rms_mm": math.sqrt(d2 / n) * 1e3 if n else None,
                        "hand_deviation_max_mm": dmax * 1e3 if n else None}
        c = self.correlation()
        best = None
        if c is not None and np.any(np.isfinite(c)):
            j = int(np.nanargmax(c))
            zero = int(np.flatnonzero(self.lag_steps == 0)[0]) if np.any(self.lag_steps == 0) else None
            best = {"lag_s": float(self.lag_steps[j] * self.dt), "correlation": float(c[j]),
                    "correlation_at_0": None if zero is None or not np.isfinite(c[zero]) else float(c[zero]),
                    "lags_searched_s": [float(self.lag_steps[0] * self.dt), self.lag_max], "n": self._c_n}
        po = self.po
        return {
            "transparency": {"force_rmse_n": out["all"]["force_rmse_n"],
                             "force_rmse_contact_n": out["contact"]["force_rmse_n"],
                             "force_rmse_free_n": out["free"]["force_rmse_n"],
                             "best_lag": best, "samples": out["all"]["n"],
                             "contact_threshold_n": self.contact_threshold},
            "hand_deviation_mm": {"all_rms": out["all"]["hand_deviation_rms_mm"],
                                  "contact_rms": out["contact"]["hand_deviation_rms_mm"],
                                  "free_rms": out["free"]["hand_deviation_rms_mm"],
                                  "contact_max": out["contact"]["hand_deviation_max_mm"],
                                  "free_max": out["free"]["hand_deviation_max_mm"]},
            "port_energy": {"energy_j": po.energy, "min_energy_j": po.min_energy, "input_j": po.e_in,
                            "output_j": po.e_out},
            "oscillation": {"dwell_force_std_n": self.max_dwell_std, "dwell_force_std_raw_n": self.max_dwell_std_raw,
                            "dwells": self.dwell_count, "settle_s": self.settle, "lowpass_s": self.lowpass,
                            "per_dwell": list(self.dwells)},
            "position_tracking": "slave.arm.tracking (the slave scores its tip against the hand pose "
                                 "the motion samples carry as truth)",
        }


@dataclass
class MasterConfig:
    predictor: str = "pf_contact"     # the one rendered to the hand
    particles: int | str = 200
    seed: int = 0
    dt: float = 1e-3
    motion_period: float = 0.02
    force_period: float = 1e-3        # the slave's sample period (paper one-step horizon)
    one_step_every: int = 5           # score the paper's one-step mode on every 5th force sample, exactly
                                      # at its time (200 per second: plenty for its statistics, 1/5 the cost)
    record_series: bool = False       # keep every prediction and truth row (offline figures; unbounded)
    calibrate: bool | str = False     # the predictors learn their models' parameters from the stream,
                                      # starting from model_params (predict/selfcal.py)
    stale_after: float = 0.05         # s without force -> start fading
    fade_time: float = 0.05           # s to fade to zero
    plausible_force: float = 1000.0   # N: beyond this a sample is garbage, not a force
    motion_noise: object | None = None
    model_params: dict = field(default_factory=lambda: dict(DEFAULT_MODEL_PARAMS))
    predictors: tuple[str, ...] | None = None   # subset of pf_contact, pf, kf, ekf, hold (default all)
    contact_input: str = "command"    # pf_contact's input u: "command" (the slave's command as rebuilt
                                      # by slave.command.CommandReplica) or "position" (our own position)
    command_blend: float = 0.02       # the slave's command blend, for the replica (slave/command.py)
    slave_predictor: str = "pf"       # the slave's predictor in charge, for the replica
    render: str = "pf"                # how the force reaches the hand: none | pf | tdpa | mmt (master/render/)
    closed_loop: bool | None = None   # the rendered force acts on the hand; None: the scenario's
                                      # [operator.hand] enabled (lee2010: open, as in the paper)
    loop_metrics: bool = True         # the summary's closed_loop block (open loop too: hand = intent there)
    contact_threshold: float = 0.1    # N: the slave's true force above this is "in contact" (metrics)
    lags: tuple[float, float] = (-0.5, 0.8)   # s: lags searched for the rendered-vs-true force correlation
    dwell_settle: float = 0.5         # s into a dwell of the intended path before its force is scored

    @classmethod
    def from_scenario(cls, sc, *, noise: bool = True, **overrides) -> "MasterConfig":
        """The config a scenario implies (its rates, its motion sensor's noise unless ``noise`` is
        False, its render method), with ``overrides`` on top; an override of None keeps the default."""
        return cls(motion_period=1.0 / sc.motion_rate, force_period=1.0 / sc.force_rate,
                   motion_noise=sc.noise["motion"].make() if noise else None,
                   **{"render": sc.render, **{k: v for k, v in overrides.items() if v is not None}})


class MasterCore:
    """Operator + device + force predictors; see module doc."""

    def __init__(self, scenario, cfg: MasterConfig, t0: float = 0.0):
        self.cfg = cfg
        self.scenario = scenario
        self.t0 = t0
        self.closed_loop = bool(scenario.closed_loop if cfg.closed_loop is None else cfg.closed_loop)
        self.operator = Operator.from_scenario(scenario, seed=component_seed(cfg.seed, "master.operator"),
                                               hand=self.closed_loop)
        self.device = HapticDevice()
        self.map = DeviceMap.from_scenario(scenario)
        self.renderer = render.make(cfg.render, predictor=cfg.predictor, dt=cfg.dt)
        only = cfg.predictors
        if only is not None:
            for name in self.renderer.needs:
                only = _with(only, name)
        self.bank = PredictorBank(standard_specs("force", with_contact=True, only=_with(only, cfg.predictor)), dim=3,
                                  particles=cfg.particles, seed=cfg.seed, model_params=cfg.model_params,
                                  calibrate=cfg.calibrate)
        if cfg.predictor not in self.bank.names:
            raise ValueError(f"unknown predictor {cfg.predictor!r}; choose from {self.bank.names}")
        self.loop = (LoopMetrics(cfg.dt, self.map.force_scale, contact_threshold=cfg.contact_threshold,
                                 lags=cfg.lags, settle=cfg.dwell_settle)
                     if cfg.loop_metrics else None)
        self.evaluator = StreamEvaluator(self.bank.names, dim=3, groups=FORCE_GROUPS, record=cfg.record_series,
                                         origin=t0)
        self.noise_rng = np.random.default_rng(component_seed(cfg.seed, "master.motion_noise"))
        self._motion_noise = None if cfg.motion_noise is None else NoiseStream(cfg.motion_noise, self.noise_rng, 4)
        if cfg.contact_input not in ("command", "position"):
            raise ValueError(f"contact_input must be 'command' or 'position', got {cfg.contact_input!r}")
        self.replica = CommandReplica(cfg.command_blend, model_params=cfg.model_params.get("motion"),
                                      slave_predictor=cfg.slave_predictor)
        self.forward_delay = ForwardDelay()
        self.history = PositionHistory()          # pf_contact's input u over time
        self._before_first_tick: collections.deque = collections.deque()    # force samples that came before it
        self._deferred: collections.deque = collections.deque()    # force samples past this tick's TAKE_IN_PER_TICK
        self._taken_this_tick = 0           # force samples taken in since the last tick ended
        self.deferred = 0                   # force samples taken in at a later tick than they came
        self._truths = 0                    # truths seen (every one_step_every-th is one-step scored)
        self.next_motion = t0
        self.motion_seq = 0
        self.last_arrival: float | None = None
        self.rejected_values = 0
        self.rejected_announcements = 0
        self.fades = 0
        self.rejected_out_of_range = 0
        self.fade_latency: list[float] = []      # s from the last arrival to a zero rendered force
        self.fade_recoveries = 0
        self._faded_out = False
        self.stale_rendered_max = 0.0
        self.max_rendered = 0.0
        self._fading = False
        self.device_pos = np.zeros(4)
        self.pose = np.zeros(4)
        self.rendered = np.zeros(3)
        self.intent = np.zeros(4)                # the operator's intended pose + tremor (device frame)
        self._last_tick: float | None = None
        self.hand_deviation = np.zeros(3)        # hand - intent (m, device frame): 0 in open loop
        self.last_predictions: dict[str, np.ndarray] = {}

    def start(self, t0: float) -> None:
        """Set the operator's time origin (the live shell calls it once set-up is done)."""
        self.t0 = t0
        self.evaluator.origin = t0
        self.next_motion = t0
        self.motion_seq = 0

    @property
    def duration(self) -> float:
        return float(self.scenario.duration)

    # -- inputs -------------------------------------------------------------
    def on_force(self, sample_time: float, arrival: float, values, truth=None) -> bool:
        """One force sample (master-clock times). Non-finite values are rejected and counted."""
        values = np.array(values, dtype=float)    # writable copy: datagram views are read-only (and numba would compile anew)
        if values.shape != (3,) or not _finite(values):
            self.rejected_values += 1
            return False
        if max(map(abs, values.tolist())) > self.cfg.plausible_force:
            self.rejected_out_of_range += 1
            return False
        if self._deferred or self._taken_this_tick >= TAKE_IN_PER_TICK:
            self._deferred.append((sample_time, arrival, values, truth))
            self.deferred += 1
            return True
        return self._take_in(sample_time, arrival, values, truth)

    def _take_in(self, sample_time: float, arrival: float, values: np.ndarray, truth) -> bool:
        """A checked force sample into the predictors and the evaluator."""
        u = self.history.at(sample_time)
        if u is None:         # before our first tick there is no u for it: the contact PF takes it in at that
            self._before_first_tick.append((sample_time, arrival, values, truth))     # tick, not with a made-up one
            return True
        if truth is not None:                       # the paper's one-step: this sample's time, predicted
            last = self.bank.last_sample_time       # from the samples before it (every one_step_every-th)
            self._truths += 1
            one = (self.bank.predict_all(sample_time, u=u)
                   if last is not None and sample_time > last and self._truths % self.cfg.one_step_every == 0
                   else None)
            self.evaluator.add_truth(sample_time, truth, arrival, one_step=one)
            if self.loop is not None:
                self.loop.on_truth(sample_time, truth)
        self._track_delay(arrival - sample_time)
        self._taken_this_tick += 1
        accepted = self.bank.observe(sample_time, values, u=u, arrival=arrival)
        if accepted:
            self.last_arrival = arrival if self.last_arrival is None else max(self.last_arrival, arrival)
        return accepted

    def _track_delay(self, delay: float) -> None:
        self.forward_delay.on_return(delay)
        self._use_delay_estimate()

    def on_forward_delay(self, delay: float) -> None:
        """The slave's echo: the forward delay (s) of the newest motion sample it had."""
        if math.isfinite(delay) and 0.0 <= delay < 10.0:
            self.forward_delay.on_echo(delay)
            self._use_delay_estimate()

    def on_slave_model(self, values) -> None:
        """The slave's announcement of the motion model its predictor uses (predict.selfcal.dynamics_vector):
        the replica follows it. One no fit could have made is counted and ignored."""
        try:
            version, params = dynamics_from_vector(values)
        except ValueError:
            self.rejected_announcements += 1
            return
        self.replica.follow(version, params)

    def _use_delay_estimate(self) -> None:
        """The replica takes samples in after the current forward-delay estimate (once there is one)."""
        value = self.forward_delay.value
        if value is not None:
            self.replica.delay = value

    def reset_session(self) -> None:
        """The slave restarted: its old force samples say nothing about the new session."""
        self.bank.reset()
        self.replica.reset()
        self.forward_delay.reset()
        self._deferred.clear()
        self.last_arrival = None

    # -- the tick -----------------------------------------------------------
    def tick(self, now: float):
        """Advance one dt at master time ``now``.

        Returns ``(motion, rendered_force)`` where ``motion`` is ``None`` or a
        ``(sent_pose, true_pose)`` pair due for sending this tick.
        """
        while self._deferred and self._taken_this_tick < TAKE_IN_PER_TICK:    # with those taken since the last
            self._take_in(*self._deferred.popleft())                         # tick: K per loop iteration
        t_run = now - self.t0
        if self.closed_loop:          # the force the device applied since the last tick has moved the hand
            intended, tremor = self.operator.intent(t_run)
            self.intent = intended + tremor
            # a late live tick: the device held its force over the ticks it missed
            steps = periods_since(self._last_tick, now, self.cfg.dt)
            self._last_tick = now
            hand = self.operator.step(t_run, self.cfg.dt, self.rendered, intent=(intended, tremor), steps=steps)
            self.hand_deviation = hand[:3] - self.intent[:3]
        else:
            hand = self.operator.position(t_run)
            if self.loop is not None:
                intended = self.operator.intent(t_run)[0]
                self.intent = hand
        self.device_pos = self.device.read(hand)   # clamp + encoder quantisation
        self.pose = np.asarray(self.map.to_slave(self.device_pos), dtype=float)
        motion = None
        if now >= self.next_motion:
            sent = self.pose
            if self.cfg.motion_noise is not None:
                sent = self.pose + self._motion_noise.next()
            motion = (sent, self.pose.copy())
            self.replica.sent(now, sent)
            self.motion_seq += 1
            self.next_motion = self.t0 + self.motion_seq * self.cfg.motion_period
        self.contact_u = self._contact_input(now)
        self.history.append(now, self.contact_u)
        while self._before_first_tick:
            self._take_in(*self._before_first_tick.popleft())

        force = np.zeros(3)
        if self.bank.last_sample_time is not None:
            preds = self.bank.predict_all(now, u=self.contact_u)
            self.last_predictions = preds
            self.evaluator.add_predictions(now, preds)
            force = self.renderer.desired(preds, now, self.bank, self.pose) * self._fade(now)
        device_force = self.renderer.port(self.map.to_device_force(force), self.device_pos, self.rendered)
        self.rendered = np.asarray(self.device.render(device_force, self.cfg.dt), dtype=float)
        if self.loop is not None:
            self.loop.on_tick(now, self.rendered, self.device_pos, self.hand_deviation, intended)
        mag = math.hypot(*self.rendered)
        self.max_rendered = max(self.max_rendered, mag)
        if self.last_arrival is not None and now - self.last_arrival > self.cfg.stale_after + self.cfg.fade_time:
            self.stale_rendered_max = max(self.stale_rendered_max, mag)
        self._taken_this_tick = 0
        return motion, self.rendered

    def _contact_input(self, now: float) -> np.ndarray:
        """pf_contact's u at ``now``: the rebuilt slave command, or our position until there is one."""
        if self.cfg.contact_input == "command":
            cmd = self.replica.command(now)
            if cmd is not None:
                return cmd[:3]
        return self.pose[:3]

    def _fade(self, now: float) -> float:
        stale = now - self.last_arrival - self.cfg.stale_after
        if stale <= 0:
            if self._fading:
                self.fade_recoveries += 1
            self._fading = False
            self._faded_out = False
            return 1.0
        if not self._fading:
            self._fading = True
            self.fades += 1
        w = max(0.0, 1.0 - stale / self.cfg.fade_time)
        if w == 0.0 and not self._faded_out:
            self._faded_out = True
            self.fade_latency.append(now - self.last_arrival)
        return w

    # -- results ------------------------------------------------------------
    def summary(self) -> dict:
        pf = self.bank.diagnostics(self.cfg.predictor) if self.cfg.predictor.startswith("pf") else {}
        if self.loop is not None:
            return {**self._summary(pf), "closed_loop": self.loop_summary()}
        return self._summary(pf)

    def loop_summary(self) -> dict:
        """The closed_loop block: the loop, the render method, the metrics (LoopMetrics)."""
        hand = self.operator.hand
        out = {"closed": self.closed_loop, "render": self.cfg.render,
               "hand": None if hand is None else {
                   "mass_kg": hand.mass, "stiffness_n_per_m": hand.stiffness, "damping_ns_per_m": hand.damping,
                   "natural_hz": hand.natural_frequency / (2 * math.pi), "damping_ratio": hand.damping_ratio},
               **self.loop.summary()}
        if hasattr(self.renderer, "diagnostics"):
            out["renderer"] = self.renderer.diagnostics()
        return out

    def _summary(self, pf: dict) -> dict:
        return {
            "stream": "force",
            "predictors": self.evaluator.scores(),
            "safety": {"force_fades": self.fades, "rejected_values": self.rejected_values,
                       "rejected_out_of_range": self.rejected_out_of_range,
                       "deferred_samples": self.deferred, "take_in_per_tick": TAKE_IN_PER_TICK,
                       "stale_after_s": self.cfg.stale_after, "fade_time_s": self.cfg.fade_time,
                       "fade_latency_s": _stats(self.fade_latency), "fade_recoveries": self.fade_recoveries,
                       "stale_rendered_max_n": self.stale_rendered_max,
                       "max_rendered_n": self.max_rendered},
            "pf": pf,
            # the slave's models the command replica followed (a calibrating slave announces them)
            "replica": {**self.replica.diagnostics(), "rejected_announcements": self.rejected_announcements},
        }
