"""Self-calibration: a predictor that learns its model's parameters from the stream as it arrives.

``SelfCalibrating`` wraps any filter of this package. It keeps the recent
samples it was given (bounded), refits the model's parameters from them every
``refit_s`` seconds of sample time (predict/fit.py: prediction error at the
stream's own delays for the dynamics and the noise scale; sign convention,
contact axes, stiffness and force cap for the contact model), and, when the
parameters changed, rebuilds its filter with them and replays the recent
samples into it. Only samples that have arrived are used: the fit is causal.
Parameters the user fixed are never refitted.
"""
from __future__ import annotations

import collections
import logging
import math
import os
import pickle
import subprocess
import sys
import threading

import numpy as np

from . import defaults, fit
from .base import CatchingUp, Predictor

log = logging.getLogger(__name__)
_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: samples before the first fit (fit.MIN_SAMPLES targets plus the filter's start)
FIRST_FIT = 25
#: a rebuilt motion or force filter is brought up to date on this many of the newest kept samples (its
#: state forgets its start within tens); a contact PF on all it kept: its particles hold the wall, which
#: may not have been touched lately. Replaying 5,000 force samples into each of a bank's pf, kf and ekf
#: held the loop's GIL often enough that the master's loop overran 450-670 of 5,000 ticks live; with 500,
#: 290-470 (seed 0, 3 demos each)
REPLAY_DYNAMICS = 500
#: the first guess where a model's constructor defaults are far from any task: the contact PF's
#: calibrated walk rates (its scene parts -- side, stiffness range, cap, noise -- are refitted at the
#: first contact; the input lag is not fitted and lee2010's lead is its slave's controller, so it
#: starts at the model's 0: on the contact families, which have none, -15 ms gave 0.16-0.69 x hold-last)
FIRST_GUESS = {"contact": {k: v for k, v in defaults.CONTACT.items() if k not in ("side", "lag")}}   # side: any dim
#: a dynamics fit resting on fewer independent prediction errors (fit._Stream.independent) is followed by
#: the next after refit_s / 8, not refit_s. Motion families, tuning seeds 1000-1014, PF / grid-searched
#: KF median / max: 0 (off) 0.92 / 1.31, 8 s streams 1.04 / 1.33; 30: 0.93 / 1.28, 1.01 / 1.20; 100 as
#: refitting at refit_s / 8 always: 0.92 / 1.29, 1.00 / 1.20. Not 100: a 1 kHz stream at 100 ms delays
#: holds about 50 in its 5,000 kept samples, and would refit four times a second for good
SETTLED_INDEPENDENT = 30
#: the dynamics' fitted parameters that the final prediction error counts (r = q / sigma^2 and tau_v;
#: sigma is the errors' scale)
FITTED_DYNAMICS = 2
#: a contact fit's misfit may exceed the start's likelihood width by this factor (SelfCalibrating._start_holds)
AGREE_WIDTH = 2.0
#: a force whose hinge misfit is within this factor of the sensor's noise is an exact hinge of its input
EXACT_HINGE = 1.25
#: the parameters each model's fit provides
FITTED = {"motion": ("q", "tau_v", "sigma", "obs_noise"), "force": ("q", "tau_v", "sigma", "obs_noise", "side"),
          "contact": ("side", "sigma", "k_min", "k_max", "f_max", "eps", "q_c", "q_b")}


#: what a dynamics model's announcement holds (dynamics_vector): the fit's version, q, tau_v (0: none),
#: sigma, then the noise law: 0 the start's, 1 Gaussian (sd), 2 Gamma (shape, scale, centred, outliers)
DYNAMICS_VECTOR = 9


def dynamics_vector(version: int, params: dict) -> np.ndarray:
    """A fitted motion (or force) model as numbers a datagram carries: the slave announces the model its
    arm's predictor uses, so the master's command replica (slave/command.py) predicts with the same."""
    from .models import GammaNoise, GaussianNoise
    law = params.get("obs_noise")
    if law is None:
        code = (0, 0, 0, 0, 0)
    elif isinstance(law, GaussianNoise):
        code = (1, law.sigma, 0, 0, 0)
    elif isinstance(law, GammaNoise):
        code = (2, law.shape, law.scale, float(law.centred), law.outliers)
    else:
        raise ValueError(f"no announcement for the noise law {law!r}")
    tau = params.get("tau_v")
    return np.array([version, params["q"], 0.0 if tau is None else tau, params["sigma"], *code], dtype=float)


def dynamics_from_vector(v) -> tuple[int, dict]:
    """(version, parameters) of an announcement; ValueError (one line) for one no fit could have made."""
    from .models import GammaNoise, GaussianNoise
    v = np.asarray(v, dtype=float)
    if v.shape != (DYNAMICS_VECTOR,):
        raise ValueError(f"a model announcement has {DYNAMICS_VECTOR} values, not {v.size}")
    version, q, tau, sigma, kind, a, b, centred, outliers = v.tolist()
    if not (np.all(np.isfinite(v)) and version >= 1 and version == int(version) and q > 0 and tau >= 0
            and sigma > 0 and kind in (0, 1, 2)):
        raise ValueError(f"implausible model announcement {v.tolist()}")
    params = {"q": q, "tau_v": None if tau == 0 else tau, "sigma": sigma}
    if kind == 1:
        params["obs_noise"] = GaussianNoise(a)
    elif kind == 2:
        params["obs_noise"] = GammaNoise(a, b, centred=bool(centred), outliers=outliers)
    return int(version), params


#: the last few fits, by model and samples: the filters of one bank (pf, kf, ekf on one stream) see the
#: same samples at the same counts, so each fit is made once (a fit is a pure function of them)
_FITS: collections.OrderedDict = collections.OrderedDict()
_FITS_KEPT = 8


def _fit_samples(model: str, t, y, a, u) -> dict | None:
    """The model's fit of the samples, or None while there are too few (pure: it runs inline, or in
    the fitting process)."""
    try:
        if model == "contact":
            return None if u is None else fit.fit_contact(y, u)
        if model == "force":
            return fit.fit_force(t, y, a)
        return fit.fit_dynamics(t, y, a)
    except ValueError:                         # too few samples yet
        return None


def _fitted(model: str, kept: "Samples") -> dict | None:
    """The model's fit of the samples (a fresh dict), or None while there are too few."""
    t, y, a = kept.t, kept.y, kept.arrival
    key = (model, t.size, t[0], t[-1], float(a.sum()), float(y.sum()), y[-1].tobytes(), kept.u is None)
    if key not in _FITS:
        u = kept.u if model == "contact" else None
        _FITS[key] = _fit_samples(model, t, y, a, u)
        while len(_FITS) > _FITS_KEPT:
            _FITS.popitem(last=False)
    got = _FITS[key]
    return None if got is None else dict(got)


#: background fits are sent from one worker thread per model: a rebuild waits only for its own kind's
#: (on one shared thread, a contact fit queued behind a bank's force fits landed 1.5-3 s late live).
#: Cost per fit on a 5 s lee2010 run (fit + decision + rebuilt filter): contact 16 ms, motion 10-20 ms,
#: force 60 ms (1 kHz dynamics)
_REFIT_THREADS: dict = {}
#: ... and each has the whole of its work -- fit, decision, rebuilt filter -- made in the process's one
#: fitting process (FitProcess; a contact fit waits there at most for a running force fit, tens of ms):
#: the thread waits for it without the GIL. Python on a loop process's second thread takes the GIL
#: from the loop thread for up to the 0.2 ms switch interval at a time: the decision alone is 1.3 ms
#: of numpy per force decision, the force fit 44-88 ms, a contact PF's rebuild 150 ms.
_REFIT_MADE = threading.Lock()


def _refit_thread(model: str):
    """The worker thread of ``model``'s background fits, made at the first call; the first such thread
    starts the fitting process (a process takes the policy and priority of the thread that starts it)."""
    with _REFIT_MADE:
        if model not in _REFIT_THREADS:
            from concurrent.futures import ThreadPoolExecutor
            _REFIT_THREADS[model] = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"selfcal-refit-{model}",
                                                       initializer=_low_priority)
            if len(_REFIT_THREADS) == 1:
                _REFIT_THREADS[model].submit(_FITTING.start)
        return _REFIT_THREADS[model]


def wait_for_fitting(timeout: float = 30.0) -> None:
    """Wait (at most ``timeout`` s) until the fitting process, if one was started, can fit: a live shell
    calls it before its loop starts, as the process's start (3-5 s of imports and compiled kernels on
    this machine) would otherwise take a short run's first fits and cores. One not ready by then is
    given up: the fits are made in this process."""
    if _REFIT_THREADS and not _FITTING.ready.wait(timeout):
        _FITTING.give_up(f"not ready after {timeout:g} s")


def _elsewhere(work, *args):
    """``work(*args)`` in the fitting process; here when that failed (then always: a process that
    failed once is not tried again) or ``work`` cannot be sent (a filter built by a lambda); nothing
    once this process is ending (_Unavailable)."""
    try:
        return _FITTING.call(work, *args)
    except _Unavailable:
        if _FITTING.ending:
            raise
        return work(*args)


class _Unavailable(Exception):
    """The fitting process cannot do this work (it failed, this process is ending, or the work cannot
    be pickled)."""


class FitProcess:
    """A child Python that makes this process's background fits: ``call(work, *args)`` sends the work
    (a picklable function or bound method) and its arguments down its stdin and reads the result back
    (pickled), one request at a time.
    It ends when its stdin closes, which is when this process ends, however it ends; in a session of
    its own, so a terminal's signals are for its parent. A plain subprocess, not multiprocessing: a
    spawned pool worker re-imports the parent's main module, which a user's unguarded script does not
    survive."""

    def __init__(self):
        self._child = None
        self.failed = False
        self.ending = False                    # this process is exiting: no more fits
        self.ready = threading.Event()         # started and warmed up, or failed
        self._one_at_a_time = threading.Lock()

    def start(self) -> None:
        try:
            self._child = subprocess.Popen(
                [sys.executable, "-c", "from predict.selfcal import serve_fits; serve_fits()"],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=_PACKAGE_ROOT, start_new_session=True)
            pickle.load(self._child.stdout)     # its hello: imported and warmed up
        except Exception as e:                  # any failure to start leaves the fits to this process
            self.give_up(f"no fitting process ({e!r})")
        finally:
            self.ready.set()
        threading._register_atexit(self.end)   # before the refit threads are joined, which may wait for it

    def call(self, work, *args):
        """The child's result of ``work(*args)``; _Unavailable when the work cannot be pickled, the
        child has failed (said once) or this process is ending."""
        try:
            request = pickle.dumps((work, args), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:                       # e.g. a filter built by a lambda: the caller does it
            raise _Unavailable from None
        self.ready.wait()
        with self._one_at_a_time:
            if self.failed or self.ending:
                raise _Unavailable
            try:
                self._child.stdin.write(request)
                self._child.stdin.flush()
                ok, value = pickle.load(self._child.stdout)
            except Exception as e:              # a dead child, a broken or garbled pipe
                if self.ending:
                    raise _Unavailable from None
                self.give_up(f"the fitting process failed ({e!r})")
                raise _Unavailable from None
        if not ok:
            raise value                         # the work's own error, as if it had been done here
        return value

    def give_up(self, why: str) -> None:
        """No more fits there: said once, the child killed and reaped."""
        if not self.failed:
            log.warning("selfcal: fits are made in the loop's process: %s", why)
        self.failed = True
        self._kill()

    def end(self) -> None:
        """At exit: a fit still waited for is dropped (the child killed), so the exit never waits on it."""
        self.ending = True
        self._kill()

    def _kill(self) -> None:
        if self._child is not None and self._child.poll() is None:
            self._child.kill()
            self._child.wait()


_FITTING = FitProcess()


def serve_fits() -> None:
    """The fitting process's loop (FitProcess): answers go to the stdout it was given, anything else
    written to stdout goes to stderr."""
    _low_priority()
    answers = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    requests = sys.stdin.buffer
    t = np.arange(200) * 0.01                   # the first fit loads the compiled kernels (0.7 s): now, on a
    _fit_samples("motion", t, np.sin(3 * t)[:, None], t + 0.05, None)   # made-up stream, not on the first samples
    try:
        pickle.dump((True, None), answers)      # ready
        answers.flush()
        while True:
            try:
                work, args = pickle.load(requests)
            except EOFError:
                return
            try:
                answer = (True, work(*args))
            except Exception as e:              # the caller raises it, as a fit made there would
                answer = (False, e)
            pickle.dump(answer, answers, protocol=pickle.HIGHEST_PROTOCOL)
            answers.flush()
    except BrokenPipeError:                     # the parent ended while a fit was made
        return


def _low_priority() -> None:
    """A refit thread or the fitting process at the lowest normal priority: a thread inherits its
    creator's policy, and a SCHED_FIFO loop's fitting thread would otherwise take the cores from the loops. Not SCHED_IDLE: a
    starved thread that holds the GIL stalls the loop thread waiting for it, and its fits land
    seconds late (Linux; elsewhere a no-op)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
    except (AttributeError, OSError):
        pass


class Samples(collections.namedtuple("Samples", "t y u arrival")):
    """Kept samples in arrival order: times (N,), values (N, D), inputs (N, D) or None (when any of
    them came without one), arrival times (N,)."""

    def rows(self, last: int | None = None):
        """(t, y, u) of each sample, of the ``last`` ones if given (a rebuilt filter's replay)."""
        lo = 0 if last is None else max(0, self.t.size - last)
        for i in range(lo, self.t.size):
            yield self.t[i], self.y[i], None if self.u is None else self.u[i]


class _Kept:
    """The last ``keep`` samples in preallocated arrays (a ring): a fit's snapshot is four array copies
    (tens of us for 5,000), not 5,000 tuples turned into arrays (1 ms per array, in one call that holds
    the GIL: the 1 kHz loop thread waited for it, and the master's period error p99 was 785 us with
    calibration against 41 us without, 5 demos each back to back)."""

    def __init__(self, keep: int, dim: int):
        self.keep = int(keep)
        self.t, self.arrival = np.empty(self.keep), np.empty(self.keep)
        self.y, self.u = np.empty((self.keep, dim)), np.empty((self.keep, dim))
        self.has_u = np.zeros(self.keep, dtype=bool)
        self.clear()

    def clear(self) -> None:
        self.n = 0                             # samples appended since the last clear

    def __len__(self) -> int:
        return min(self.n, self.keep)

    def append(self, t: float, y, u, arrival: float) -> None:
        i = self.n % self.keep
        self.t[i], self.y[i], self.arrival[i] = t, y, arrival
        self.has_u[i] = u is not None
        if u is not None:
            self.u[i] = u
        self.n += 1

    def snapshot(self) -> Samples:
        n = len(self)
        order = np.arange(self.n - n, self.n) % self.keep
        has_u = self.has_u[order]
        return Samples(self.t[order], self.y[order], self.u[order] if n and has_u.all() else None,
                       self.arrival[order])


class _ContactWatch:
    """Whether the force samples since a contact fit call for the next fit early (refit_s / 8 after
    the last, not refit_s): one passes the cap in use by 3 noise sds (the fit had seen shallower
    presses only: it capped the force at CAP_HEADROOM x their peak), or as many samples in contact came
    again as the fit had (a first contact's fit reads the few hundred samples of one press). Contact
    families, seeds 1000-1014: a stiff wall's first fit capped at 7 N while the press went to 15 N, and
    the PF was 0.47 x hold-last, 5.8 N off for a second."""

    def __init__(self, noise: float, in_contact: int, cap: float):
        self.level, self.cap = fit.CONTACT_SDS * noise, cap + 3 * noise
        self.left = in_contact

    def contradicted(self, y: np.ndarray) -> bool:
        force = max(map(abs, y.tolist()))       # (a 3-vector: the builtins are faster than numpy's here)
        if force > self.level:
            self.left -= 1
        return force > self.cap or self.left <= 0


class SelfCalibrating(Predictor):
    def __init__(self, build, model: str, dim: int, fixed: dict | None = None, *, start: dict | None = None,
                 refit_s: float = 2.0, keep: int = 5000, relative_change: float = 0.2, background: bool = False):
        """``build(**params)`` makes the inner filter; ``fixed`` are the user's parameters (kept),
        ``start`` the ones to begin with until a fit replaces them (e.g. calibrated defaults).
        ``background``: fits are made, decided on and rebuilt in the fitting process, so a live loop
        never waits for one (10-200 ms); a rebuilt filter is brought up to date on the samples that
        came meanwhile a few per observe and then replaces the one in use (not reproducible to the
        sample: the offline runs and replay fit inline)."""
        if model not in FITTED:
            raise ValueError(f"self-calibration knows models {sorted(FITTED)}, not {model!r}")
        self._build_fn, self.model, self.dim = build, model, dim
        self.fixed = dict(fixed or {})
        self.refit_s, self.relative_change = float(refit_s), float(relative_change)
        start = FIRST_GUESS.get(model) if start is None else start
        self.start = {k: v for k, v in (start or {}).items() if k not in self.fixed}
        # a contact start with sides describes a scene: it stands while the fits agree with it
        self._scene_start = model == "contact" and "side" in self.start
        self.params: dict = {}                 # the fitted ones in use
        self.sign = 1.0                        # contact: -1 when the sensor reports the force by the tip
        self.contact_seen = False              # contact: a fit has seen the force follow the input
        self.fits = 0
        self.refits_applied = 0
        self._kept = _Kept(keep, dim)
        self._now = -math.inf                  # the latest time predicted at: an arrival time's proxy
        self._seen, self._next_count, self._next_fit = 0, FIRST_FIT, None
        self._excited = True                   # the last fit saw movement beyond the noise
        self._independent = math.inf          # the independent prediction errors the last fit rested on
        self._watch = None                     # contact: _ContactWatch of the last fit that saw a contact
        self._refitted_at = -math.inf          # the sample time of the last refit
        self._params_excited = True            # the parameters in use came from such a fit (or the user)
        self.background = bool(background)
        self._job, self._since = None, []      # the background fit running, and the samples since it began
        self._catching_up = None               # (decision, CatchingUp): a finished fit's filter catching up
        self._lag = 0.0
        self.inner = build(**self.start, **self.fixed)
        if self.background:
            _refit_thread(model)               # its thread and process start now, before a loop does

    # -- the Predictor protocol -------------------------------------------------
    @property
    def last_sample_time(self):
        return self.inner.last_sample_time

    def observe(self, sample_time, value, u=None, arrival: float | None = None) -> bool:
        checked = self._checked(sample_time, value, u)
        if checked is None:                    # a non-finite value or time never reaches the samples a fit reads
            self.inner._counts["nonfinite"] += 1
            return False
        return self._observe_checked(*checked, arrival)

    def _observe_checked(self, sample_time: float, y: np.ndarray, u, arrival: float | None = None) -> bool:
        """observe() of a sample that passed _checked() (predict/bank.py checks it once for all its
        predictors)."""
        arrival = max(sample_time, self._now) if arrival is None else float(arrival)
        self._poll()                           # a finished background fit first: this sample goes to its filter
        self._kept.append(sample_time, y, u, arrival)
        if self._job is not None:
            self._since.append((sample_time, y.copy(), None if u is None else u.copy()))
        elif self._catching_up is not None:
            decision, catching_up = self._catching_up
            catching_up.add(sample_time, decision["sign"] * y, None if u is None else u.copy())
        ok = self.inner._observe_checked(sample_time, y if self.sign == 1.0 else self.sign * y, u)
        if ok:
            self._newest = y
        self._seen += 1
        if self._watch is not None and self._watch.contradicted(y):
            self._next_fit = min(self._next_fit, self._refitted_at + self.refit_s / 8)
        # refit early and often at first (after 25, 50, 100, ... samples), then every refit_s
        if self._seen >= self._next_count or (self._next_fit is not None and sample_time >= self._next_fit):
            self._next_count = 2 * self._seen
            self._refitted_at = sample_time
            self._refit()
            # until a fit took or the start parameters held against one (contact: until it has seen a
            # contact), while the stream has not moved beyond its noise, or while the last fit rested
            # on few independent errors, look again soon
            settled = ((self.refits_applied or self.start) and self._excited
                       and (self.model != "contact" or self.contact_seen)
                       and self._independent >= SETTLED_INDEPENDENT)
            self._next_fit = sample_time + (self.refit_s if settled else self.refit_s / 8)
        return ok

    def predict(self, t, u=None):
        """The inner filter's estimate; until the first fit, without start parameters, the newest sample
        (a hold: defaults made for another scene could do worse than not predicting)."""
        self._now = max(self._now, t)
        if not self.refits_applied and len(self._kept) and not self.start:
            return self._newest.copy()
        estimate = self.inner.predict(t, u)
        return estimate if self.sign == 1.0 else self.sign * estimate

    def reset(self) -> None:
        self._kept.clear()
        self._now = -math.inf
        self._seen, self._next_count, self._next_fit = 0, FIRST_FIT, None
        self._watch, self._refitted_at, self._independent = None, -math.inf, math.inf
        self._job, self._since = None, []      # a background fit still running is forgotten
        self._catching_up = None
        self.inner.reset()

    @property
    def pending(self) -> bool:
        """A background fit is running, or the filter it rebuilt is still catching up."""
        return self._job is not None or self._catching_up is not None

    def in_use(self) -> dict:
        """The parameters its filter was built with: the model's defaults, under the start (or the
        first guess), the user's and the fit's."""
        return {**self._model_defaults(), **self._base(), **self.fixed, **self.params}

    def diagnostics(self) -> dict:
        d = dict(self.inner.diagnostics())
        d.update(fits=self.fits, refits_applied=self.refits_applied, fitted=dict(self.params), sign=self.sign)
        if self.background:
            d["refit_lag_s"] = self._lag       # the longest a background fit took, in sample time
        return d

    # -- fitting ---------------------------------------------------------------
    def _refit(self) -> None:
        """Fit the kept samples; inline, or (background) in the fitting process, sent from the refit
        thread, adopted when it is done (one at a time: the next waits until its filter caught up)."""
        if not self.background:
            decision, inner = self._work(self._kept.snapshot())
            if decision is not None:
                self._adopt(decision, inner)
            return
        if self._job is None and self._catching_up is None:
            self._job = _refit_thread(self.model).submit(_elsewhere, self._work, self._kept.snapshot())
            self._since = []

    def __getstate__(self):
        """What the fitting process needs to decide and rebuild (``_work``): not the filter in use,
        the kept samples (sent as the argument) or the background bookkeeping."""
        state = dict(self.__dict__)
        for k in ("inner", "_kept", "_job", "_since", "_catching_up"):
            state.pop(k, None)
        return state

    def _work(self, kept: Samples):
        """The decision and, if it changes the model, the rebuilt filter: inline, or a copy of this
        predictor in the fitting process (the loop thread changes none of what it reads until it adopts
        the result)."""
        decision = self._decide(kept)
        return decision, None if decision is None else self._rebuilt(decision, kept)

    def _poll(self) -> None:
        """Take a finished background fit: adopted at once when it keeps the filter, else its rebuilt
        filter catches up on the samples that came meanwhile, a few per call, and then replaces it."""
        job = self._job
        if job is not None and job.done():
            self._job = None
            try:
                decision, inner = job.result()
            except Exception as e:             # a fit that failed is dropped: the loop goes on with the model in use
                log.warning("selfcal: a %s fit failed and was dropped (%r)", self.model, e)
                decision = None
            if self._since:                    # how late it landed (diagnostics)
                self._lag = max(self._lag, self._since[-1][0] - self._since[0][0])
            if decision is not None and inner is None:
                self._adopt(decision, None)
            elif decision is not None:
                self._catching_up = decision, CatchingUp(
                    inner, [(ts, decision["sign"] * yy, uu) for ts, yy, uu in self._since])
            self._since = []
        if self._catching_up is not None and self._catching_up[1].step():
            (decision, caught_up), self._catching_up = self._catching_up, None
            self._adopt(decision, caught_up.predictor)

    def _decide(self, kept: Samples) -> dict | None:
        """What a fit of ``kept`` changes: None without a fit (too few samples); else the fit's flags and,
        under "params", the parameters to rebuild with (None: keep the ones in use). Reads, never writes."""
        t, y, a = kept.t, kept.y, kept.arrival
        got = _fitted(self.model, kept)
        if got is None:
            return None
        cost = got.pop("cost", None)
        got.pop("prediction_rmse", None)
        independent = got.pop("independent", math.inf)
        excited = got.pop("excited", True)
        keep = {"excited": excited, "contact_seen": self.contact_seen, "params": None, "independent": independent,
                "contact_fit": {k: got[k] for k in ("noise", "in_contact")} if got.get("contact") else None}
        holding = not self.start and not self.refits_applied        # hold-last until now: any fit is better
        if not excited and not holding and self._params_excited:
            return keep                        # a fit at rest never replaces a moving one or the start: the
                                               # next move may break it
        # the first fit that sees movement replaces one made at rest (whose window, mostly rest, would
        # favour it); otherwise a fit must predict clearly better than the parameters in use
        first_movement = excited and not self._params_excited
        if cost is not None and not holding and not first_movement and \
                not self._better(cost, independent, t, y, a):
            law = got.get("obs_noise")
            if "obs_noise" not in FITTED[self.model] or "obs_noise" in self.fixed or \
                    self._same_law(law, self.params.get("obs_noise")):
                return keep                    # the parameters in use predict as well: keep them
            # the dynamics in use predict as well, but the noise law differs (it does not change the
            # prediction cost, which sees only the mean and variance): the law alone is adopted
            got = {**{k: v for k, v in self.params.items() if k != "obs_noise"},
                   **({} if law is None else {"obs_noise": law})}
        sign = got.pop("sign", self.sign)
        if not got.get("contact", True) and (self.contact_seen or self.start):
            return keep                        # no contact in the samples: nothing to say against the model in
                                               # use (a free-space noise level is no contact model's width)
        keep["contact_seen"] = got.pop("contact", self.contact_seen)
        if self._scene_start and not self.params and self._start_holds(got, sign):
            return keep                        # the data agree with the start's scene: it stands
        new = {k: v for k, v in got.items() if k in FITTED[self.model] and k not in self.fixed}
        if self.model == "contact" and "side" in new and "side" in self.params:
            # a contact axis once found stays one (a window may hold too little of it to show again)
            new["side"] = tuple(o if n == 0 else n for n, o in zip(new["side"], self.params["side"]))
        if sign == self.sign and not self._changed(new):
            return keep
        return {**keep, "params": new, "sign": sign}

    def _rebuilt(self, decision: dict, kept: Samples):
        """A filter with the decision's parameters that has seen ``kept`` (None: nothing to rebuild)."""
        if decision["params"] is None:
            return None
        inner = self._build_fn(**{**self._base(), **self.fixed, **decision["params"]})
        # dynamics forget their start: the last samples bring them up to date
        for ts, yy, uu in kept.rows(None if self.model == "contact" else REPLAY_DYNAMICS):
            inner.observe(ts, decision["sign"] * yy, uu)
        return inner

    def _adopt(self, decision: dict, inner) -> None:
        """A decision taken: ``inner`` (None: keep the filter in use) is up to date with every sample."""
        self.fits += 1
        self._excited, self.contact_seen = decision["excited"], decision["contact_seen"]
        self._independent = decision["independent"]
        if inner is not None:
            self.sign, self.params = decision["sign"], decision["params"]
            self._params_excited = decision["excited"]
            self.refits_applied += 1
            inner._counts = self.inner._counts     # the counts are of the samples given to this predictor, not of replays
            self.inner = inner
        seen = decision["contact_fit"]
        if seen is not None:
            self._watch = _ContactWatch(seen["noise"], seen["in_contact"], self.in_use()["f_max"])

    def _better(self, cost: float, independent: float, t, y, a) -> bool:
        """Whether fitted dynamics predict the recent samples clearly (5 %) better, at their own delays,
        than the parameters in use (early data, e.g. an operator at rest, can fit anything), once their
        cost is raised by what fitting these very samples gains: Akaike's final prediction error
        (1 + k/m) / (1 - k/m) for k = 2 fitted dynamics on m independent errors (Ljung, System
        Identification, 1999, ch. 16). Without it a fit of lee2010's first 38 motion samples (50 Hz, about
        7 independent errors) "predicted 5 % better" than the calibrated defaults and then predicted the
        rest 10 % worse (seeds 100-105, closed loop: slave PF 0.589 of hold-last against 0.535).
        Against dynamics fitted earlier on (mostly) the same samples, which share that gain, there is no
        penalty: the families' first fits, made on little data, must give way soon."""
        penalty = 1.0
        if "q" not in self.params:             # the dynamics in use are the start (or the defaults)
            if independent <= FITTED_DYNAMICS + 1:
                return False
            penalty = (1 + FITTED_DYNAMICS / independent) / (1 - FITTED_DYNAMICS / independent)
        cur = {**self._model_defaults(), **self.start, **self.params, **self.fixed}
        axes = None if self.model == "motion" else range(self.dim)
        try:
            in_use = fit.dynamics_cost(t, y, a, cur["q"], cur["tau_v"], cur["sigma"], axes=axes)
            return penalty * cost < 0.95 * in_use
        except (ValueError, KeyError, ZeroDivisionError):
            return True

    def _base(self) -> dict:
        """What a fit's parameters are put on: the start, or where the start is a contact scene (which a
        fit replaces only when it contradicts it), the first guess: the scene's parameters that no fit
        provides go with it (lee2010's input lead is its slave's controller; kept on the contact
        families' seeds 3000-3005 it gave 0.17-0.54 x hold-last, median 0.33, against 0.08)."""
        if self._scene_start:
            return {k: v for k, v in FIRST_GUESS["contact"].items() if k not in self.fixed}
        return self.start

    def _start_holds(self, got: dict, sign: float) -> bool:
        """Whether a contact fit agrees with a start that describes a scene (one with contact sides, as
        the calibrated defaults the live master begins with). It agrees when it has the same sign
        convention; its main contact is on one of the start's hinge axes (on its side, where the start
        fixes one) and any other on a hinge or a friction axis of the start (a tangential force that
        grows with the press reads as a line too); its stiffness range meets the start's; no force
        passes the start's cap by more than 3 noise sds; the start's likelihood width is no narrower
        than the sensor's noise nor than the fit's misfit / AGREE_WIDTH; and both say the same about
        whether the force is an exact hinge of u (a misfit within EXACT_HINGE of the noise) or a hinge
        seen through a lagging arm. The width is not compared more closely: a first fit's misfit, from
        a few hundred correlated samples of one press, comes out at a third of what many presses show
        (lee2010: 0.54 against 1.6 N).
        While it agrees the start stands: a fit of the first presses does not match a calibration made
        on many runs of that scene (lee2010, fresh seeds 200-209, closed loop: 0.540 x hold-last
        adopting the first fit, 0.499 keeping the agreeing start). The first fit that contradicts it
        replaces it."""
        st = {**self._model_defaults(), **self.start, **self.fixed}
        if sign != self.sign:
            return False
        start_side = np.broadcast_to(np.asarray(st["side"], dtype=float), (self.dim,))
        main = got["axis"]
        if start_side[main] == 0 or start_side[main] * got["side"][main] < 0:
            return False                       # the main contact is on an axis, or a side, the start has none on
        for s0, s1 in zip(start_side, got["side"]):
            if s1 != 0 and s0 == 0 and not st["friction"]:
                return False                   # another contact axis, where the start has no friction to read it
        spread = fit.STIFFNESS_SPREAD          # the fit's own stiffness prior spans this factor either way
        return (st["k_min"] / spread <= got["stiffness"] <= st["k_max"] * spread
                and got["peak"] <= st["f_max"] + 3 * got["noise"]
                and got["noise"] <= st["sigma"] and got["sigma"] <= AGREE_WIDTH * st["sigma"]
                and (st["sigma"] <= EXACT_HINGE * got["noise"]) == (got["sigma"] <= EXACT_HINGE * got["noise"]))

    def _model_defaults(self) -> dict:
        """The model constructor's defaults of the parameters that decide between fits."""
        from .models import MODELS
        import inspect
        sig = inspect.signature(MODELS[self.model].__init__).parameters
        return {k: sig[k].default for k in ("q", "tau_v", "sigma", "k_min", "k_max", "f_max", "side", "friction") if k in sig}

    def _same_law(self, a, b) -> bool:
        """Whether two fitted noise laws (None: Gaussian) are alike: the same kind, shapes within
        relative_change."""
        if a is None or b is None or type(a) is not type(b):
            return a is b
        if not hasattr(a, "shape"):             # a law given, not fitted (Gaussian): alike when equal
            return a == b
        return abs(math.log(a.shape / b.shape)) <= math.log1p(self.relative_change)

    def _changed(self, new: dict) -> bool:
        old = self.params
        if set(new) != set(old):
            return True
        for k, v in new.items():
            w = old[k]
            if k == "obs_noise":
                if not self._same_law(v, w):
                    return True
            elif isinstance(v, tuple) or isinstance(w, tuple) or v is None or w is None:
                if not np.array_equal(np.asarray(v, dtype=float), np.asarray(w, dtype=float), equal_nan=True):
                    return True
            elif abs(math.log(max(v, 1e-300) / max(w, 1e-300))) > math.log1p(self.relative_change):
                return True
        return False

    def _checked(self, sample_time, value, u):
        return self.inner._checked(sample_time, value, u)
