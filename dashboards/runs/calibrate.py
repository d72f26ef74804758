"""Calibrate the master's contact-PF parameters on seeds >= 100 (never the evaluation seeds 0-9).

    python -m dashboards.runs.calibrate [--seeds 100 101] [--jobs 2]
    python -m dashboards.runs.calibrate --grid lag=0,-0.01 --contact-only   # one parameter, the rest as frozen

1. One offline lee2010 run per calibration seed captures the master's delayed force stream
   (sample time, arrival time, noisy value, true value, the contact PF's input u at sample
   time, and u at every 1 kHz tick: the slave command the master rebuilds, master/core.py).  The force stream does not depend on the master's
   predictors (the operator model takes no force feedback), so it is captured once.
2. Every candidate of a small grid is replayed on the captured streams exactly as the
   master core runs it (observe at arrival, predict at every tick with the current u),
   scored like predict/evaluation.py (each truth against the newest tick at or before it,
   3-D RMSE over the whole run), and the grid point with the lowest mean RMSE is printed.
Bounded: 16 grid points x 4 seeds, ~4 min on 2 cores (2 seeds cannot tell the top points apart).  The chosen values are frozen by
hand into predict/defaults.py (docs/calibration.md).
"""
from __future__ import annotations

import argparse
import itertools
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from predict import defaults

#: The search space (--grid replaces it).  The contact parameters outside it stay at their frozen values
#: (physics of the lee2010 task: a wall on x, friction/levels on y, z; q_c, q_b, lag, q_logk, f_max from
#: earlier grids, docs/calibration.md).
GRID = {"sigma": (0.5, 1.5), "k_max": (300.0, 600.0), "mu_max": (0.3, 1.0), "v_slip": (0.005, 0.02)}
#: Signal-only force models (pf, ekf, kf on `force`): (process-noise intensity q in N^2/s^3, velocity
#: correlation time tau_v in s; None = constant velocity).
FORCE_Q = ((10.0, None), (1e5, 0.005), (1e5, 0.01), (3e5, 0.005), (1e6, 0.003))
#: Slave motion models (pf, kf on `motion`): (white-acceleration intensity q in m^2/s^3, velocity
#: correlation time tau_v in s; None = constant velocity), first seed only.
MOTION_Q = ((0.1, None), (0.3, None), (0.1, 0.3), (0.2, 0.2), (0.07, 0.3), (0.1, 0.5))


def _force_job(args):
    d, kind, (q, tau_v) = args
    return replay(d, kind, "force", {"side": defaults.FORCE["side"], "q": q, "tau_v": tau_v})


def _motion_job(args):
    seed, (q, tau_v) = args
    from dashboards.runs.offline import OfflineConfig, run
    r = run(OfflineConfig(seed=seed, master={"predictors": ("hold",)}, master_predictor="hold",
                          slave={"predictors": ("pf", "kf", "hold")}, model_params={"motion": {"q": q, "tau_v": tau_v}}))
    return {k: v["full"]["rmse"] for k, v in r["slave"]["predictors"].items()}


def capture(seed: int) -> dict:
    import master.core as mc
    from dashboards.runs.offline import OfflineConfig, run
    rec = {"obs": [], "tick": []}
    of, ot = mc.MasterCore.on_force, mc.MasterCore.tick

    def on_force(self, ts, arr, vals, truth=None):
        rec["obs"].append((ts, arr, np.array(vals, dtype=float), np.array(truth, dtype=float), self.history.at(ts)))
        return of(self, ts, arr, vals, truth)

    def tick(self, now):
        out = ot(self, now)
        rec["tick"].append((now, np.array(self.contact_u, dtype=float)))
        return out

    mc.MasterCore.on_force, mc.MasterCore.tick = on_force, tick
    try:
        run(OfflineConfig(seed=seed, master={"predictors": ("hold",)}, master_predictor="hold"))
    finally:
        mc.MasterCore.on_force, mc.MasterCore.tick = of, ot
    o = rec["obs"]
    return {"ts": np.array([a[0] for a in o]), "arr": np.array([a[1] for a in o]),
            "y": np.array([a[2] for a in o]), "truth": np.array([a[3] for a in o]),
            "u": np.array([a[4] for a in o]), "tt": np.array([a[0] for a in rec["tick"]]),
            "tu": np.array([a[1] for a in rec["tick"]])}


def replay(d: dict, kind: str, model: str, params: dict, seed: int = 0, particles: int = 200) -> float:
    """3-D full-delay RMSE of one predictor on a captured stream (as the master core runs it)."""
    import predict
    kw = {"particles": particles} if kind == "pf" else {}
    p = predict.make(kind, model=model, dim=3, seed=seed, **kw, **params)
    use_u = model == "contact"
    order = np.argsort(d["arr"], kind="stable")
    arr = d["arr"][order]
    tt, tu = d["tt"], d["tu"]
    P = np.full((len(tt), 3), np.nan)
    j = 0
    for i, now in enumerate(tt):
        while j < len(arr) and arr[j] <= now:
            k = order[j]
            p.observe(d["ts"][k], d["y"][k], u=d["u"][k] if use_u else None)
            j += 1
        if p.last_sample_time is not None:
            P[i] = p.predict(now, u=tu[i] if use_u else None)
    ok = np.isfinite(P[:, 0])
    i = np.searchsorted(tt[ok], d["ts"], side="right") - 1      # the newest tick at or before each truth
    m = i >= 0
    return float(np.sqrt(np.mean(np.sum((P[ok][i[m]] - d["truth"][m]) ** 2, axis=1))))


def _job(args):
    d, params = args
    return replay(d, "pf", "contact", params)


def _grid_arg(text: str) -> tuple:
    """KEY=V1,V2,... -> (key, values): one contact parameter's candidates."""
    from predict.models import model_parameters
    key, sep, values = text.partition("=")
    if not sep or key not in model_parameters("contact"):
        raise argparse.ArgumentTypeError(f"{text!r}: expected KEY=V1,V2,... with KEY one of "
                                         f"{', '.join(model_parameters('contact'))}")
    try:
        return key, tuple(float(v) for v in values.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: the values must be numbers") from None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dashboards.runs.calibrate")
    ap.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102, 103])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--grid", type=_grid_arg, action="append", metavar="KEY=V1,V2,...",
                    help="search these contact parameters instead of the built-in grid (repeatable); the others "
                         "stay at their frozen values (predict/defaults.py)")
    ap.add_argument("--contact-only", action="store_true", help="skip the signal-only force and motion grids")
    a = ap.parse_args(argv)
    if min(a.seeds) < 100:
        ap.error("calibration seeds must be >= 100 (0-99 are for evaluation)")
    grid = dict(a.grid) if a.grid else GRID
    base = {k: v for k, v in defaults.CONTACT.items() if k not in grid}
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.jobs) as ex:
        streams = list(ex.map(capture, a.seeds))
        holds = [replay(d, "hold", "force", {}) for d in streams]
        keys = list(grid)
        cands = [dict(base, **dict(zip(keys, v))) for v in itertools.product(*grid.values())]
        jobs = [(d, c) for c in cands for d in streams]
        res = np.array(list(ex.map(_job, jobs))).reshape(len(cands), len(streams))
        if a.contact_only:
            fres = mres = None
        else:
            fj = [(d, k, q) for q in FORCE_Q for k in ("pf", "ekf", "kf") for d in streams]
            fres = np.array(list(ex.map(_force_job, fj))).reshape(len(FORCE_Q), 3, len(streams)).mean(axis=2)
            mres = list(ex.map(_motion_job, [(a.seeds[0], q) for q in MOTION_Q]))
    print(f"seeds {a.seeds}; hold-last 3-D force RMSE {np.round(holds, 3).tolist()} N")
    order = np.argsort(res.mean(axis=1))
    for i in order:
        c = {k: cands[i][k] for k in keys}
        print(f"  {json.dumps(c)}  rmse {res[i].mean():.3f} N  ({res[i].mean() / np.mean(holds):.2f} x hold)")
    best = {k: cands[order[0]][k] for k in keys}
    print("chosen:", json.dumps(dict(base, **best)))
    if fres is None:
        print(f"wall {time.perf_counter() - t0:.0f} s")
        return 0
    print("signal-only force models, 3-D RMSE (N), mean over seeds:")
    for q, row in zip(FORCE_Q, fres):
        print(f"  q={q[0]:g} tau_v={q[1]}: pf {row[0]:.3f}  ekf {row[1]:.3f}  kf {row[2]:.3f}")
    print("  chosen force (q, tau_v) by the PF's RMSE:", FORCE_Q[int(np.argmin(fres[:, 0]))])
    print(f"motion (seed {a.seeds[0]}), 3-D RMSE (mm):")
    for (q, tau_v), m in zip(MOTION_Q, mres):
        print(f"  q={q:g} tau_v={tau_v}: " + "  ".join(f"{k} {v * 1e3:.3f}" for k, v in m.items()))
    print("  chosen motion (q, tau_v):", MOTION_Q[int(np.argmin([m["pf"] for m in mres]))])
    print(f"wall {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
