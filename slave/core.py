"""The slave's functional core: delayed motion in, arm physics, contact force out.

Time is an argument (seconds on the slave's clock), so the same core runs in
the live process (slave/__main__.py, wall clock, real UDP) and in the offline
driver (dashboards/runs/offline.py, simulated time).

Each tick: every predictor estimates the master's *current* pose from the
delayed samples; the one in charge is the arm's target; the world steps one
dt (and every dt a late live tick missed); the tip's contact force is the
sample sent back (plus sensor noise, as in the paper). Safety: predictions are not extrapolated more than
``max_horizon`` past the newest sample (hold instead), and when no motion has
arrived for ``hold_timeout`` the arm safe-stops: its target freezes at the
tip's present pose, so it stops and does not push.

Bad values: non-finite or wrongly shaped samples are rejected (``rejected_values``);
positions beyond ``plausible_range`` (1 m from the base, |roll| > 4 pi) are rejected
as ``rejected_out_of_range``; the rest that lie outside the reachable workspace are
clamped by the world (``targets_clamped`` counts the ticks). A non-finite prediction
is never given to the arm (hold instead, ``nonfinite_predictions``).
Measured for docs/safety.md: ``safe_stop_latency_s`` (last arrival -> safe stop),
``stop_settle_s`` (safe stop -> tip slower than 1 mm/s), ``resumes`` and outages.
"""
from __future__ import annotations

import bisect
import collections
import math
from dataclasses import dataclass, field

import numpy as np

from predict.evaluation import StreamEvaluator
from netem.link.pacing import periods_since
from netem.link.stats import duration_stats as _stats
from predict.bank import finite as _finite
from predict.bank import PredictorBank, component_seed, standard_specs, with_predictor as _with
from predict.models import NoiseStream
from predict.selfcal import dynamics_vector
from slave.command import MOTION_MODEL_PARAMS, CommandBlender
from slave.world import World

#: Time step of the predictor-slope velocity feed-forward (s).
VELOCITY_STEP = 0.005
#: How often a self-calibrating slave announces its motion model to the master (s): a fit is adopted
#: every 2 s at most, so the replica follows within a delay and this
ANNOUNCE_EVERY_S = 0.25

MOTION_GROUPS = {"position": slice(0, 3), "roll": slice(3, 4), "x": slice(0, 1)}

#: Model parameters of the slave's motion predictors (calibrated on seeds ≥ 100 of the
#: offline lee2010 run, never on the evaluation seeds; docs/calibration.md).
DEFAULT_MODEL_PARAMS: dict = {"motion": MOTION_MODEL_PARAMS}


@dataclass
class SlaveConfig:
    scene: str = "lee2010"
    predictor: str = "pf"             # the one that drives the arm
    particles: int | str = 200
    seed: int = 0
    dt: float = 1e-3
    motion_period: float = 0.02       # the master's sample period (paper one-step horizon)
    hold_timeout: float = 0.2         # s without motion -> safe stop
    max_horizon: float = 0.3          # s past the newest sample beyond which we hold
    plausible_range: float = 1.0      # m: |x|, |y|, |z| beyond this is garbage, not a pose
    force_noise: object | None = None  # a predict.models noise law with .sample(rng, size), or None
    model_params: dict = field(default_factory=lambda: dict(DEFAULT_MODEL_PARAMS))
    predictors: tuple[str, ...] | None = None   # subset of pf, kf, ekf, hold (default all)
    command_blend: float = 0.02       # s over which a new sample's jump of the estimate is spread (slave/command.py)
    record_series: bool = False       # keep every prediction and truth row (offline figures; unbounded)
    calibrate: bool | str = False          # the predictors learn their models' parameters from the stream,
                                      # starting from model_params (predict/selfcal.py)
    feedforward: str = "auto"         # arm velocity feed-forward: "model" (the predictor's slope),
                                      # "command" (the world differentiates the command) or "auto"
                                      # (model in contact, command in free space; docs/slave.md)

    @classmethod
    def from_scenario(cls, sc, *, noise: bool = True, **overrides) -> "SlaveConfig":
        """The config a scenario implies (its scene, motion rate, its force sensor's noise unless
        ``noise`` is False), with ``overrides`` on top; an override of None keeps the default."""
        return cls(scene=sc.scene, motion_period=1.0 / sc.motion_rate,
                   force_noise=sc.noise["force"].make() if noise else None,
                   **{k: v for k, v in overrides.items() if v is not None})


class TipTracking:
    """How far the tip is from the operator's true pose (transparency), in free space and overall.

    The truth arrives with the delayed samples, so the tip's recent poses are kept
    (``keep`` ticks) and each true pose is compared with the tip at the tick nearest its
    sample time. In contact the wall holds the tip back by design, so the free-space
    figure is the one that says how well the arm follows.
    """

    def __init__(self, keep: int = 2048):
        self._t = collections.deque(maxlen=keep)
        self._tip = collections.deque(maxlen=keep)
        self._contact = collections.deque(maxlen=keep)
        self._early: collections.deque = collections.deque(maxlen=keep)   # truths newer than the last tick
        self._sums = {"all": [0.0, 0], "free": [0.0, 0]}

    def on_tick(self, t: float, tip: np.ndarray, in_contact: bool) -> None:
        self._t.append(t)
        self._tip.append(tip[:3])
        self._contact.append(bool(in_contact))
        early = self._early
        while early and early[0][0] <= t:
            self.on_truth(*early.popleft())

    def on_truth(self, t: float, truth) -> None:
        ts = self._t
        if ts and t > ts[-1]:            # delay below one tick (no proxy): match at the next tick
            self._early.append((t, truth))
            return
        if not ts or t < ts[0]:
            return
        i = bisect.bisect_left(ts, t)
        if i == len(ts) or (i > 0 and t - ts[i - 1] < ts[i] - t):
            i -= 1
        e2 = float(np.sum((self._tip[i] - np.asarray(truth, dtype=float)[:3]) ** 2))
        for key in ("all",) if self._contact[i] else ("all", "free"):
            self._sums[key][0] += e2
            self._sums[key][1] += 1

    def summary(self) -> dict:
        out = {}
        for key, (s2, n) in self._sums.items():
            out[f"{key}_rmse_m"] = math.sqrt(s2 / n) if n else None
            out[f"{key}_n"] = n
        return out


class SlaveCore:
    """Predictors + world + force sensing; see module doc."""

    def __init__(self, cfg: SlaveConfig):
        self.cfg = cfg
        if cfg.feedforward not in ("model", "command", "auto"):
            raise ValueError(f"feedforward must be 'model', 'command' or 'auto', got {cfg.feedforward!r}")
        self.world = World(scene=cfg.scene, dt=cfg.dt, seed=cfg.seed)
        self.blender = CommandBlender(cfg.command_blend)
        self.bank = PredictorBank(standard_specs("motion", only=_with(cfg.predictors, cfg.predictor)), dim=4, particles=cfg.particles,
                                  seed=cfg.seed, model_params=cfg.model_params,
                                  calibrate=cfg.calibrate)
        if cfg.predictor not in self.bank.names:
            raise ValueError(f"unknown predictor {cfg.predictor!r}; choose from {self.bank.names}")
        self.evaluator = StreamEvaluator(self.bank.names, dim=4, groups=MOTION_GROUPS, record=cfg.record_series)
        self.tracking = TipTracking()
        self._next_announcement = -math.inf
        self.noise_rng = np.random.default_rng(component_seed(cfg.seed, "slave.force_noise"))
        self._force_noise = None if cfg.force_noise is None else NoiseStream(cfg.force_noise, self.noise_rng, 3)
        self.last_arrival: float | None = None
        self.origin: float | None = None     # sample time of the first motion sample (run time 0)
        self.safe_stopped = False
        self.safe_stops = 0
        self.held_ticks = 0
        self.rejected_values = 0
        self.rejected_out_of_range = 0
        self.targets_clamped = 0
        self.nonfinite_predictions = 0
        self.safe_stop_latency: list[float] = []    # s from the last arrival to each safe stop
        self.stop_settle: list[float] = []          # s from each safe stop to tip speed < 1 mm/s
        self.outages: list[float] = []              # s from each safe stop to the resume
        self.resumes = 0
        self._stopped_at: float | None = None
        self._settling = False
        self._prev_tip = None
        self.home = np.array(self.world.state.tip, dtype=float)
        self.max_excursion = 0.0
        self._frozen_target = None
        self.state = None
        self.contact_ticks = 0
        self.max_force = 0.0
        self.last_predictions: dict[str, np.ndarray] = {}
        self._last_tick: float | None = None
        self._last_target = None
        self.missed_samples: list = []          # (t, force_sent, force_true) of the periods a late tick caught up
        self.late_periods = 0

    # -- inputs -------------------------------------------------------------
    def on_motion(self, sample_time: float, arrival: float, values, truth=None) -> bool:
        """One motion sample (slave-clock times). Non-finite values are rejected and counted."""
        values = np.array(values, dtype=float)    # writable copy: datagram views are read-only (and numba would compile anew)
        if values.shape != (4,) or not _finite(values):
            self.rejected_values += 1
            return False
        r = self.cfg.plausible_range
        if abs(values[0]) > r or abs(values[1]) > r or abs(values[2]) > r or abs(values[3]) > 4 * np.pi:
            self.rejected_out_of_range += 1
            return False
        if self.origin is None:
            self.origin = sample_time
            if self.evaluator.origin is None:      # windows are relative to the first session's start
                self.evaluator.origin = sample_time
        if truth is not None:
            last = self.bank.last_sample_time       # the paper's one-step: this sample's time, predicted
            one = self.bank.predict_all(sample_time) if last is not None and sample_time > last else None
            self.evaluator.add_truth(sample_time, truth, arrival, one_step=one)
            self.tracking.on_truth(sample_time, truth)
        accepted = self.bank.observe(sample_time, values, arrival=arrival)
        if accepted:
            self.last_arrival = arrival if self.last_arrival is None else max(self.last_arrival, arrival)
        return accepted

    def reset_session(self) -> None:
        """The master restarted: forget its samples, keep the arm where it is."""
        self.bank.reset()
        self.last_arrival = None
        self.origin = None

    # -- the tick -----------------------------------------------------------
    def tick(self, now: float):
        """Advance to slave time ``now``; returns (force_sent, force_true, world_state) at ``now``.

        On time that is one dt. A late live tick steps the world once for every period it missed too,
        the arm following the command interpolated from the last tick's: a real arm and its sensor do
        not stop while the controller's process is late, and the force they give must not depend on
        the host's load. Those periods' force samples, ``(t, sent, true)``, are in ``missed_samples``
        for the shell to send first."""
        self._velocity = None
        target = np.asarray(self._target(now), dtype=float)
        steps = periods_since(self._last_tick, now, self.cfg.dt)
        self.missed_samples = []
        for i in range(1, steps):
            w = i / steps
            self.world.step(self._last_target + w * (target - self._last_target), target_velocity=self._velocity)
            self.missed_samples.append((self._last_tick + w * (now - self._last_tick), *self._sense()))
        self.late_periods += steps - 1
        self._last_tick, self._last_target = now, target
        self.state = self.world.step(target, target_velocity=self._velocity)
        self.targets_clamped += bool(self.state.target_clamped)
        tip = np.asarray(self.state.tip, dtype=float)
        self.tracking.on_tick(now, tip, self.state.in_contact)
        self.max_excursion = max(self.max_excursion, math.dist(tip[:3], self.home[:3]))
        if self._settling and self._prev_tip is not None:
            if math.dist(tip[:3], self._prev_tip[:3]) / self.cfg.dt < 1e-3:
                self._settling = False
                self.stop_settle.append(now - self._stopped_at)
        self._prev_tip = tip
        return (*self._sense(), self.state)

    def _sense(self):
        """(force_sent, force_true) after a world step: the sensor's reading (plus its noise) and the truth."""
        state = self.world.state
        f_true = np.asarray(state.force, dtype=float)
        self.contact_ticks += bool(state.in_contact)
        self.max_force = max(self.max_force, math.hypot(*f_true))
        f_sent = f_true
        if self.cfg.force_noise is not None:
            f_sent = f_true + self._force_noise.next()
        return f_sent, f_true

    def _target(self, now: float):
        last = self.bank.last_sample_time
        if last is None:                      # nothing yet: stay where we are
            return self._hold_tip()
        if now - self.last_arrival > self.cfg.hold_timeout:
            if not self.safe_stopped:
                self.safe_stopped = True
                self.safe_stops += 1
                self._frozen_target = None
                self.safe_stop_latency.append(now - self.last_arrival)
                self._stopped_at = now
                self._settling = True
            return self._hold_tip()
        if self.safe_stopped:
            self.resumes += 1
            self.outages.append(now - self._stopped_at)
            self._settling = False
        self.safe_stopped = False
        self._frozen_target = None
        horizon = min(now, last + self.cfg.max_horizon)
        if horizon < now:
            self.held_ticks += 1
        preds = self.bank.predict_all(horizon)
        self.last_predictions = preds
        self.evaluator.add_predictions(now, preds)
        target = preds[self.cfg.predictor]
        if not _finite(target):
            self.nonfinite_predictions += 1
            return self._hold_tip()
        ff = self.cfg.feedforward
        if ff == "model" or (ff == "auto" and self.world.state.in_contact):
            self._velocity = self._model_velocity(horizon, target) if horizon == now else np.zeros(4)
        return self.blender(now, target, last)

    def _model_velocity(self, t: float, at_t: np.ndarray) -> np.ndarray:
        """The predictor's own velocity at ``t`` (its estimate's slope with the state it has now).

        This is the impedance controller's velocity feed-forward. Differentiating the
        command instead would turn every new sample's re-estimate (a step, even when
        blended over 20 ms) into a velocity pulse that rings the arm against the wall.
        """
        h = VELOCITY_STEP
        before = self.bank.predictors[self.cfg.predictor].predict(t - h)
        v = (at_t - before) / h
        return v if _finite(v) else np.zeros(4)

    def _hold_tip(self):
        if self.cfg.feedforward != "command":
            self._velocity = np.zeros(4)
        if self._frozen_target is None:
            self._frozen_target = np.array(self.world.state.tip, dtype=float)
        self.blender.hold(self._frozen_target)
        return self._frozen_target

    def model_announcement(self, now: float):
        """Every ANNOUNCE_EVERY_S, once a fit has replaced the start: the motion model the arm's predictor
        uses (predict.selfcal.dynamics_vector), for the master's command replica; else None. Repeated, so
        a lost datagram only delays it."""
        p = self.bank.predictors[self.cfg.predictor]
        if now < self._next_announcement or not getattr(p, "refits_applied", 0):
            return None
        self._next_announcement = now + ANNOUNCE_EVERY_S
        return dynamics_vector(p.refits_applied, p.in_use())

    # -- results ------------------------------------------------------------
    def summary(self) -> dict:
        pf = self.bank.diagnostics(self.cfg.predictor) if self.cfg.predictor.startswith("pf") else {}
        return {
            "stream": "motion",
            "predictors": self.evaluator.scores(),
            "safety": {"safe_stops": self.safe_stops, "held_ticks": self.held_ticks,
                       "rejected_values": self.rejected_values,
                       "rejected_out_of_range": self.rejected_out_of_range,
                       "targets_clamped": self.targets_clamped,
                       "nonfinite_predictions": self.nonfinite_predictions,
                       "hold_timeout_s": self.cfg.hold_timeout,
                       "safe_stop_latency_s": _stats(self.safe_stop_latency),
                       "stop_settle_s": _stats(self.stop_settle),
                       "resumes": self.resumes, "outage_s": _stats(self.outages),
                       "safe_stopped_at_end": self.safe_stopped},
            "arm": {"home": self.home.tolist(),
                    "tip_end": None if self.state is None else list(map(float, self.state.tip)),
                    "max_excursion_m": self.max_excursion,
                    "tracking": self.tracking.summary()},
            "pf": pf,
            "contact": {"ticks": self.contact_ticks, "max_force_n": self.max_force},
            "late_periods": self.late_periods,
        }

