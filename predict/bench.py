"""`python -m predict bench`: median microseconds per observe+predict, beside a plain numpy bootstrap step.

A benchmark, not a test: it prints figures; nothing asserts on time.
"""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np

from . import defaults, make
from .models import GammaNoise

#: the master's contact parameters
MASTER_CONTACT = defaults.CONTACT


def _median_us(fn, reps):
    ts = np.empty(reps)
    for i in range(reps):
        t0 = time.perf_counter_ns()
        fn(i)
        ts[i] = time.perf_counter_ns() - t0
    return float(np.median(ts)) / 1e3


def numpy_bootstrap(n, seed=0):
    """The reference: a plain vectorised numpy bootstrap step (random walk, Gaussian, systematic)."""
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 1.0, n)

    def step(i):
        nonlocal x
        x = x + rng.normal(0.0, 0.1, n)
        lw = -0.5 * ((0.0 - x) / 0.5) ** 2
        w = np.exp(lw - lw.max())
        w /= w.sum()
        c = np.cumsum(w)
        c[-1] = 1.0
        x = x[np.searchsorted(c, (rng.random() + np.arange(n)) / n)]
        return float(np.dot(w, x))
    return step


def numpy_cv_bootstrap(n, dt=1e-3, q=1.0, sigma=5e-4, seed=0):
    """The same filter as pf/motion 1-D (CV state, two normals per particle) in plain numpy."""
    rng = np.random.default_rng(seed)
    X = rng.normal(0.0, 1e-3, (n, 2))
    l00 = np.sqrt(q * dt ** 3 / 3); l10 = q * dt ** 2 / 2 / l00; l11 = np.sqrt(q * dt - l10 ** 2)
    lw = np.full(n, -np.log(n))

    def step(i):
        nonlocal X, lw
        z = rng.standard_normal((2, n))
        X = np.stack([X[:, 0] + dt * X[:, 1] + l00 * z[0], X[:, 1] + l10 * z[0] + l11 * z[1]], axis=1)
        lw = lw - 0.5 * ((0.0 - X[:, 0]) / sigma) ** 2
        w = np.exp(lw - lw.max())
        w /= w.sum()
        lw = np.log(w)
        if 1.0 / np.dot(w, w) < n / 2:
            c = np.cumsum(w)
            c[-1] = 1.0
            X = X[np.searchsorted(c, (rng.random() + np.arange(n)) / n)]
            lw = np.full(n, -np.log(n))
        return float(np.dot(w, X[:, 0] + 0.1 * X[:, 1]))
    return step


def _signal(reps, dim, rate, seed=1):
    rng = np.random.default_rng(seed)
    t = np.arange(reps + 200) / rate
    y = 0.02 * np.sin(2 * np.pi * 0.7 * t)[:, None] + 5e-4 * rng.standard_normal((t.size, dim))
    return t, y


def filter_pair(p, delay, rate, reps, dim=1, u=None):
    """observe(sample k) + predict(time of sample k + delay samples): the loop a receiver runs."""
    t, y = _signal(reps, dim, rate)
    for i in range(50):                                    # warm up (and compile on first use)
        p.observe(t[i], y[i], u); p.predict(t[i] + delay / rate, u)
    off = 50

    def step(i):
        k = off + i
        p.observe(t[k], y[k], u)
        p.predict(t[k] + delay / rate, u)
    return step


def first_call_ms():
    """Fresh interpreter: import time and first observe+predict (numba cache load or compile)."""
    code = ("import time; t0=time.perf_counter(); import predict; t1=time.perf_counter();"
            "p=predict.make('pf'); p.observe(0.0, 0.0); p.observe(0.02, 0.0); p.predict(0.1);"
            "t2=time.perf_counter(); print((t1-t0)*1e3, (t2-t1)*1e3)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    a, b = out.stdout.split()
    return float(a), float(b)


def run(reps=2000, quick=False):
    if quick:
        reps = 300
    imp, first = first_call_ms()
    print(f"fresh process: import predict {imp:.0f} ms, first pf observe+predict {first:.0f} ms "
          "(numba kernels load from cache; delete predict/__pycache__ to see a full compile)")
    print(f"{'case':44s} {'median us':>10s} {'ratio to walk':>15s} {'to CV':>8s}")
    rows = []
    for n in (200, 1000, 10000, "kld"):
        ref_n = 200 if n == "kld" else n
        r = reps if ref_n < 10000 else reps // 4
        ref = _median_us(numpy_bootstrap(ref_n), r)
        ref_cv = _median_us(numpy_cv_bootstrap(ref_n), r)
        print(f"{'numpy bootstrap step (random walk), N=' + str(ref_n):44s} {ref:10.1f}")
        print(f"{'numpy bootstrap step (same CV model), N=' + str(ref_n):44s} {ref_cv:10.1f}")
        for delay in (5, 130):
            p = make("pf", model="motion", particles=n, seed=0)
            r = reps if n != 10000 else reps // 4
            us = _median_us(filter_pair(p, delay, 1000.0, r), r)
            label = f"pf motion 1-D N={n} delay={delay} (n={p.diagnostics()['n_particles']})"
            print(f"{label:44s} {us:10.1f} {us / ref:15.2f} {us / ref_cv:8.2f}")
            rows.append((n, delay, us, ref, ref_cv))
    print("per-call cost in the live loops (observe + predict, one sample per tick):")
    gamma = {"obs_noise": GammaNoise(2.0, 3.5e-4, outliers=0.01)}       # a fitted skewed-noise law
    for kind, model, dim, u, extra in (("pf", "motion", 4, None, {}), ("pf", "motion", 4, None, gamma),
                                       ("kf", "motion", 4, None, {}),
                                       ("ekf", "motion", 4, None, {}), ("hold", "motion", 4, None, {}),
                                       ("pf", "contact", 3, np.array([0.3, 0.0, 0.05]), {}),
                                       ("pf", "contact", 3, np.array([0.3, 0.0, 0.05]), MASTER_CONTACT),
                                       ("pf", "force", 3, None, {"side": (-1, 0, 0)}),
                                       ("kf", "force", 3, None, {}), ("ekf", "force", 3, None, {"side": (-1, 0, 0)}),
                                       ("hold", "force", 3, None, {})):
        p = make(kind, model=model, dim=dim, seed=0, **extra)
        us = _median_us(filter_pair(p, 100, 1000.0, reps, dim=dim, u=u), reps)
        label = (kind + ' ' + model + ' dim=' + str(dim) + (' (master params)' if extra is MASTER_CONTACT else '')
                 + (' (Gamma noise law)' if extra is gamma else ''))
        print(f"{label:44s} {us:10.1f}")
    print("the same, self-calibrating as live (fits in the fitting process, adopted meanwhile), and not:")
    from .selfcal import wait_for_fitting
    for kind, model, dim, u in (("pf", "force", 3, None), ("kf", "force", 3, None),
                                ("pf", "contact", 3, np.array([0.3, 0.0, 0.05]))):
        start = MASTER_CONTACT if model == "contact" else defaults.FORCE
        plain = make(kind, model=model, dim=dim, seed=0, **start)
        calibrating = make(kind, model=model, dim=dim, seed=0, calibrate="background", start=start)
        wait_for_fitting()
        us = [_median_us(filter_pair(p, 100, 1000.0, reps, dim=dim, u=u), reps) for p in (plain, calibrating)]
        print(f"{kind + ' ' + model + ' dim=' + str(dim) + ' calibrating / not':44s} {us[1]:10.1f} {us[0]:10.1f}"
              f"  ({calibrating.fits} fits)")
    return rows
