"""python -m dashboards experiment table2|pf-vs-ekf|figures: the paper's experiments, with statistics.

table2     motion and force error vs particle count (paper Table 2): PF (and the master's contact PF),
           KF, EKF, the paper's EKF (``ekf-paper``) and hold-last, in the paper's one-step mode
           x̂(k−n+1|k−n) and in full-delay mode x̂(k|k−n), MSE and RMSE, mean ± 95 % Student-t CI over
           seeds, and the change from the first particle count paired by seed, in each metric.
           Force rows vary the MASTER's particle count (the slave stays at 200, so the force truth
           is the same for every N); motion rows vary the slave's (the motion truth never depends
           on it). The experiment checks both: hold-last must score identically across N.
pf-vs-ekf  PF vs EKF (fair and the paper's textbook one), KF, hold and the contact PF on force, in the
           paper's 3.0–3.5 s window and each run's own largest-delay 0.5 s window, both modes (paper
           Fig. 6); the paper EKF's lock-ups; fig6.png.
figures    one seed's fig3.png … fig6.png: the paper's Figures 3–6 (delay both ways; true vs
           delayed; predicted vs true; PF vs EKF in the window).

Every run is an offline run (dashboards.runs.offline: the live cores and netem paths in simulated
time), on local processes (``--jobs``) or on a Dask cluster (``--scheduler tcp://HOST:PORT``), with
identical numbers either way; ``results.json`` keeps timing and host details under ``run_info``.
Evaluation seeds start at 200 (``--first-seed``): calibration used 100–105, earlier reports 0–9.
``--noise-reading paper`` runs the paper's reading of its Gamma(2, 3) noise (docs/results/noise-reading.md).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats

from netem.link import runtime
from dashboards.runs import sweep
from dashboards.runs.offline import NOISE_READINGS, OfflineConfig, check_config

PAPER_TABLE2 = {100: (2.824, 192.5), 200: (2.809, 189.6), 300: (2.724, 187.1),
                400: (2.704, 185.8), 500: (2.680, 179.7)}
PAPER_PF_EKF_WINDOW = {"pf": 198.0, "ekf": 846.0}     # "MSE ... mN" in the paper, 3.0–3.5 s
#: The slave's particle count in table2's force rows (and everywhere else).
SLAVE_PARTICLES = 200
FIRST_SEED = 200
#: stream -> (summary side, first-level group name in the summaries, display unit, factor from SI)
STREAMS = {"motion": ("slave", "3-D", "mm", 1e3), "force": ("master", "3-D", "mN", 1e3)}
#: Units of MSE as reported: mm² (motion) and N² (force); RMSE: mm and mN.
MSE_UNIT = {"motion": ("mm²", 1e6), "force": ("N²", 1.0)}
RMSE_UNIT = {"motion": ("mm", 1e3), "force": ("mN", 1e3)}
MODES = ("one_step", "full")
MODE_NAME = {"one_step": "one-step x̂(k−n+1|k−n)", "full": "full delay x̂(k|k−n)"}
GROUPS = ("x", "3d")

#: Contact/lock-up detection on force x (N, s): a contact is |f_x| >= CONTACT_N for >= CONTACT_MIN_S;
#: a predictor is locked through it if |f̂_x| < LOCK_N at every tick from its first sample's arrival
#: (start + the run's largest delay) to its end.
CONTACT_N, CONTACT_MIN_S, LOCK_N = 1.0, 0.2, 0.1


def mean_ci(values, level: float = 0.95) -> dict:
    """Mean and half-width of the Student-t confidence interval of the mean."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"mean": None, "ci": None, "n": 0}
    if x.size == 1:
        return {"mean": float(x[0]), "ci": None, "n": 1}
    half = stats.t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size)
    return {"mean": float(x.mean()), "ci": float(half), "n": int(x.size)}


# ----------------------------------------------------------------------------- the runs

def _paper_params() -> dict:
    """The defaults, with the slave's motion PF drawing from the prior, the paper's importance density
    (the default elsewhere is the locally optimal one: docs/predict.md); with no self-calibration
    (_base), the tables reproduce the paper's fixed-parameter filters."""
    from predict import defaults
    return {"motion": {**defaults.MOTION, "proposal": "prior"}, "force": dict(defaults.FORCE),
            "contact": dict(defaults.CONTACT)}


def _paper_ekf_params() -> dict:
    """The paper's parameters with the master's EKF on the paper's textbook hinge."""
    p = _paper_params()
    p["force"]["ekf_variant"] = "paper"
    return p


def _base(args) -> dict:
    return dict(scenario=args.scenario, duration=args.duration, preset=args.preset, calibrate=False,
                noise_reading=args.noise_reading, particles=SLAVE_PARTICLES, model_params=_paper_params())


def ref_job(args, seed: int, analyse: bool = True) -> dict:
    """Every predictor on both sides at 200 particles: the KF/EKF/hold rows, and the PFs at 200."""
    return {"kind": "ref", "particles": SLAVE_PARTICLES, "seed": seed, "config": dict(_base(args), seed=seed),
            "analyse": analyse}


def paper_ekf_job(args, seed: int) -> dict:
    """The same run with the master's EKF on the paper's model (its ``ekf`` becomes the ekf-paper row);
    hold-last rides along to check that the force stream is the reference run's."""
    return {"kind": "ekf-paper", "particles": SLAVE_PARTICLES, "seed": seed, "analyse": True,
            "config": dict(_base(args), seed=seed, model_params=_paper_ekf_params(),
                           master={"predictors": ("ekf", "hold")}, slave={"predictors": ("pf",)})}


def force_job(args, n, seed: int) -> dict:
    """The master's PFs at n particles, the slave at 200 (the force truth does not change with n)."""
    return {"kind": "force", "particles": n, "seed": seed,
            "config": dict(_base(args), seed=seed, master={"particles": n, "predictors": ("pf", "hold")},
                           slave={"predictors": ("pf",)})}


def motion_job(args, n, seed: int) -> dict:
    """The slave's PF at n particles (the motion truth is the operator's: it never changes with n)."""
    return {"kind": "motion", "particles": n, "seed": seed,
            "config": dict(_base(args), seed=seed, slave={"particles": n, "predictors": ("pf", "hold")},
                           master={"predictors": ()})}


def seeds_of(args) -> list[int]:
    return list(range(args.first_seed, args.first_seed + args.seeds))


def run_jobs(jobs: list[dict], args, label: str, client=None):
    if args.live:
        return _run_live(jobs, label)
    return sweep.run_sweep(jobs, label, workers=args.jobs, client=client)


# ----------------------------------------------------------------------------- series analyses (in the worker)

def _window_errors(t, est, truth_t, truth_v, lo, hi, cols) -> dict:
    """MSE/RMSE/MAE of one-step estimates (rows at their own sample times t) against the truth, lo <= t <= hi."""
    sel = (t >= lo) & (t <= hi)
    if not sel.any():
        return {"mse": None, "rmse": None, "mae": None, "n": 0}
    idx = np.searchsorted(truth_t, t[sel])
    idx = np.clip(idx, 0, len(truth_t) - 1)
    ok = truth_t[idx] == t[sel]
    err = est[sel][ok][:, cols] - truth_v[idx[ok]][:, cols]
    e = np.sqrt(np.sum(err ** 2, axis=1))
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"mse": None, "rmse": None, "mae": None, "n": 0}
    mse = float(np.mean(e ** 2))
    return {"mse": mse, "rmse": mse ** 0.5, "mae": float(np.mean(e)), "n": int(e.size)}


def _contacts(t, fx, min_s=CONTACT_MIN_S, level=CONTACT_N) -> list[tuple[float, float]]:
    """Maximal intervals of |f_x| >= level lasting >= min_s (sample times, s)."""
    on = np.abs(fx) >= level
    out, i, n = [], 0, len(on)
    while i < n:
        if on[i]:
            j = i
            while j + 1 < n and on[j + 1]:
                j += 1
            if t[j] - t[i] >= min_s:
                out.append((float(t[i]), float(t[j])))
            i = j + 1
        else:
            i += 1
    return out


def analyse_series(res: dict, series: dict) -> dict:
    """What the summaries do not hold: one-step errors in the windows, contacts and lock-ups."""
    from predict.evaluation import DELAY_WINDOW_S, PAPER_WINDOW
    out = {}
    for side, groups in (("master", {"3d": slice(0, 3), "x": slice(0, 1)}),
                         ("slave", {"3d": slice(0, 3), "x": slice(0, 1)})):
        s = series[side]
        tt, tv = s["truth"]
        names = [k.split("/", 1)[1] for k in s if k.startswith("one_step/")]
        own = next((e["delay_window"].get("start_s") for e in res[side]["predictors"].values()
                    if e.get("delay_window")), None)
        side_out = {}
        for name in names:
            t1, v1 = s[f"one_step/{name}"]
            entry = {"one_step_window": {g: _window_errors(t1, v1, tt, tv, *PAPER_WINDOW, c) for g, c in groups.items()}}
            if own is not None:
                entry["one_step_delay_window"] = {g: _window_errors(t1, v1, tt, tv, own, own + DELAY_WINDOW_S, c)
                                                  for g, c in groups.items()}
            side_out[name] = entry
        out[side] = side_out
    # lock-ups of the force predictors (x axis, full delay)
    tt, tv = series["master"]["truth"]
    max_delay = float(np.max(series["delay_down"])) if len(series["delay_down"]) else 0.0
    contacts = _contacts(tt, tv[:, 0])
    lock = {}
    for key, (tp, vp) in series["master"].items():
        if not key.startswith("full/"):
            continue
        name = key.split("/", 1)[1]
        at_zero = np.abs(vp[:, 0]) < LOCK_N
        missed, locked_s = [], 0.0
        for a, b in contacts:
            sel = (tp >= a + max_delay) & (tp <= b)
            if sel.any():
                locked_s += float(at_zero[sel].sum()) * float(np.median(np.diff(tp))) if len(tp) > 1 else 0.0
                if np.all(at_zero[sel]):
                    missed.append([a, b])
        # the paper's window: ticks in contact whose contact began at least max_delay before (its samples
        # have arrived) while the estimate is ~0 N
        sel = (tp >= PAPER_WINDOW[0]) & (tp <= PAPER_WINDOW[1])
        win_ticks = win_locked = 0
        if sel.any():
            now = np.abs(np.interp(tp[sel], tt, tv[:, 0])) >= CONTACT_N
            then = np.abs(np.interp(tp[sel] - max_delay, tt, tv[:, 0])) >= CONTACT_N
            known = now & then
            win_ticks = int(known.sum())
            win_locked = int((known & at_zero[sel]).sum())
        lock[name] = {"contacts_missed": missed, "locked_in_contact_s": locked_s,
                      "window_contact_ticks": win_ticks, "window_locked_ticks": win_locked}
        out["master"].setdefault(name, {})["lockup"] = lock[name]
    out["contacts"] = [list(c) for c in contacts]
    out["max_delay_down_s"] = max_delay
    return out


# ----------------------------------------------------------------------------- reading the results

def _entry(res: dict | None, side: str, name: str, mode: str, group: str) -> dict:
    """{mse, rmse, mae, n} of one predictor, mode and group ("x" or "3d") of a run (or {})."""
    if res is None:
        return {}
    if mode.startswith("one_step_"):
        e = ((res.get("extras") or {}).get(side, {}).get(name, {}).get(mode) or {})
        return e.get(group) or {}
    e = res[side]["predictors"].get(name, {}).get(mode) or {}
    return (e.get("x") or {}) if group == "x" else e


def _metric(res, side, name, mode, group, metric):
    return _entry(res, side, name, mode, group).get(metric)


class Runs:
    """The sweep's results by (kind, particles, seed); the ekf-paper run's ``ekf`` read as ``ekf-paper``."""

    def __init__(self, results: list):
        self.by = {(r["kind"], r["particles"], r["seed"]): r for r in results if r is not None}

    def get(self, kind, n, seed):
        return self.by.get((kind, n, seed))

    def stream(self, stream: str, name: str, n, seed):
        """The run whose ``side`` scores ``name`` at n particles (None: missing), and the name in it."""
        if name == "ekf-paper":
            return self.get("ekf-paper", SLAVE_PARTICLES, seed), "ekf"
        if name in ("pf", "pf_contact") and n is not None and n != SLAVE_PARTICLES:
            return self.get(stream, n, seed), name
        return self.get("ref", SLAVE_PARTICLES, seed), name


# ----------------------------------------------------------------------------- table 2

#: (stream, predictor) rows of Table 2; PFs have one row per particle count.
T2_PFS = (("motion", "pf"), ("force", "pf"), ("force", "pf_contact"))
T2_FIXED = (("motion", "kf"), ("motion", "ekf"), ("motion", "hold"),
            ("force", "kf"), ("force", "ekf"), ("force", "ekf-paper"), ("force", "hold"))


def table2_jobs(args) -> list[dict]:
    jobs = []
    for s in seeds_of(args):
        jobs.append(ref_job(args, s))
        jobs.append(paper_ekf_job(args, s))
        for n in args.particles:
            if n != SLAVE_PARTICLES:
                jobs.append(force_job(args, n, s))
                jobs.append(motion_job(args, n, s))
    return jobs


def _row(runs: Runs, seeds, stream, name, n) -> dict:
    side = STREAMS[stream][0]
    row = {"stream": stream, "predictor": name, "particles": n}
    for mode in MODES:
        row[mode] = {}
        for g in GROUPS:
            vals = {"mse": [], "rmse": []}
            for s in seeds:
                r, key = runs.stream(stream, name, n, s)
                for m in vals:
                    vals[m].append(_metric(r, side, key, mode, g, m))
            row[mode][g] = {m: mean_ci(v) for m, v in vals.items()}
    return row


def _paired(runs: Runs, seeds, counts) -> dict:
    """Change of each PF error from counts[0] to the other counts, per seed, in % of that metric.

    Every count runs the same seeds (operator, noise, delays and the truth), so the per-seed
    difference removes the seed-to-seed spread; its Student-t 95 % CI says whether it is resolved.
    MSE and RMSE changes are reported side by side and never mixed."""
    base = counts[0]
    out = []
    for stream, name in T2_PFS:
        side = STREAMS[stream][0]
        for mode in MODES:
            for g in GROUPS:
                for metric in ("mse", "rmse"):
                    for n in counts[1:]:
                        rel = []
                        for s in seeds:
                            ra, ka = runs.stream(stream, name, base, s)
                            rb, kb = runs.stream(stream, name, n, s)
                            a, b = _metric(ra, side, ka, mode, g, metric), _metric(rb, side, kb, mode, g, metric)
                            if a and b is not None:
                                rel.append((b - a) / a * 100)
                        ci = mean_ci(rel)
                        out.append({"stream": stream, "predictor": name, "mode": mode, "group": g, "metric": metric,
                                    "particles": n, **ci,
                                    "resolved": ci["ci"] is not None and abs(ci["mean"]) > ci["ci"]})
    return {"base": base, "changes_percent": out}


def _truth_checks(runs: Runs, seeds, counts) -> dict:
    """Hold-last must score identically in every run of a seed: else the truth moved with N."""
    bad = []
    for s in seeds:
        ref = runs.get("ref", SLAVE_PARTICLES, s)
        if ref is None:
            continue
        for kind, side in (("force", "master"), ("motion", "slave"), ("ekf-paper", "master")):
            ns = [SLAVE_PARTICLES] if kind == "ekf-paper" else [n for n in counts if n != SLAVE_PARTICLES]
            for n in ns:
                r = runs.get(kind, n, s)
                if r is not None and r[side]["predictors"]["hold"] != ref[side]["predictors"]["hold"]:
                    bad.append(f"{kind} N={n} seed={s}")
    return {"hold_identical_in_every_run_of_a_seed": not bad, "differs": bad}


def lockup_summary(runs: Runs, seeds, names=("ekf-paper", "ekf", "pf")) -> dict:
    """Per force predictor: runs with a lock-up (a contact with |f̂_x| < LOCK_N throughout), contacts missed."""
    out = {}
    for name in names:
        locked, missed, contacts, n_runs, win_frac, locked_s = [], 0, 0, 0, [], []
        for s in seeds:
            r, key = runs.stream("force", name, None, s)
            ex = (r or {}).get("extras")
            if not ex or key not in ex["master"] or "lockup" not in ex["master"][key]:
                continue
            lk = ex["master"][key]["lockup"]
            n_runs += 1
            contacts += len(ex["contacts"])
            missed += len(lk["contacts_missed"])
            locked.append(1.0 if lk["contacts_missed"] else 0.0)
            locked_s.append(lk["locked_in_contact_s"])
            if lk["window_contact_ticks"]:
                win_frac.append(lk["window_locked_ticks"] / lk["window_contact_ticks"])
        out[name] = {"runs": n_runs, "runs_locked": int(sum(locked)), "rate": mean_ci(locked),
                     "contacts": contacts, "contacts_missed": missed,
                     "window_locked_fraction": mean_ci(win_frac), "locked_in_contact_s": mean_ci(locked_s)}
    return out


def table2(args, client=None) -> dict:
    counts = args.particles
    seeds = seeds_of(args)
    if args.live:
        return table2_live(args, counts, seeds)
    results, failures, info = run_jobs(table2_jobs(args), args, "table2", client)
    runs = Runs(results)
    rows = [_row(runs, seeds, st, nm, n) for st, nm in T2_PFS for n in counts]
    rows += [_row(runs, seeds, st, nm, None) for st, nm in T2_FIXED]
    return {"experiment": "table2", "mode": "offline", "scenario": args.scenario, "preset": args.preset,
            "noise_reading": args.noise_reading, "seeds": seeds, "particles": counts,
            "slave_particles": SLAVE_PARTICLES, "runs": len(results), "rows": rows,
            "paired": _paired(runs, seeds, counts), "checks": _truth_checks(runs, seeds, counts),
            "lockups": lockup_summary(runs, seeds),
            "paper": {str(k): v for k, v in PAPER_TABLE2.items()}, "missing": failures, "run_info": info}


# ----------------------------------------------------------------------------- pf vs ekf

PF_EKF_NAMES = ("pf_contact", "pf", "ekf", "ekf-paper", "kf", "hold")
PF_EKF_MODES = ("window", "one_step_window", "delay_window", "one_step_delay_window", "full", "one_step")
#: (label, numerator, denominator, mode, metric) of the per-seed ratios reported
RATIOS = (("EKF / PF, 3.0–3.5 s MSE, full delay", "ekf", "pf", "window", "mse"),
          ("EKF / PF, 3.0–3.5 s MSE, one-step", "ekf", "pf", "one_step_window", "mse"),
          ("ekf-paper / PF, 3.0–3.5 s MSE, full delay", "ekf-paper", "pf", "window", "mse"),
          ("ekf-paper / PF, 3.0–3.5 s MSE, one-step", "ekf-paper", "pf", "one_step_window", "mse"),
          ("ekf-paper / PF, own delay window MSE, full delay", "ekf-paper", "pf", "delay_window", "mse"),
          ("EKF / PF, own delay window MSE, full delay", "ekf", "pf", "delay_window", "mse"),
          ("pf_contact / hold, run RMSE, full delay", "pf_contact", "hold", "full", "rmse"),
          ("PF / hold, run RMSE, full delay", "pf", "hold", "full", "rmse"))


def pf_vs_ekf_jobs(args) -> list[dict]:
    jobs = []
    for s in seeds_of(args):
        jobs += [ref_job(args, s), paper_ekf_job(args, s)]
    return jobs


def _force_metric(runs: Runs, name: str, seed: int, mode: str, group: str, metric: str):
    r, key = runs.stream("force", name, None, seed)
    return _metric(r, "master", key, mode, group, metric)


def _ratio(runs, seeds, num, den, mode, metric, group="3d", only=None):
    vals = []
    for s in seeds:
        if only is not None and s not in only:
            continue
        a, b = _force_metric(runs, num, s, mode, group, metric), _force_metric(runs, den, s, mode, group, metric)
        vals.append(a / b if a is not None and b else None)
    return mean_ci(vals)


def pf_vs_ekf(args, client=None) -> dict:
    seeds = seeds_of(args)
    if args.live:
        raise runtime.UsageError("pf-vs-ekf --live is not offered: the ekf-paper row and the series analyses "
                                 "need the offline driver")
    results, failures, info = run_jobs(pf_vs_ekf_jobs(args), args, "pf-vs-ekf", client)
    runs = Runs(results)
    force = {name: {mode: {g: {m: mean_ci([_force_metric(runs, name, s, mode, g, m) for s in seeds])
                               for m in ("mse", "rmse", "mae")} for g in GROUPS} for mode in PF_EKF_MODES}
             for name in PF_EKF_NAMES}
    motion = {name: {mode: {m: mean_ci([_metric(runs.get("ref", SLAVE_PARTICLES, s), "slave", name, mode, "3d", m)
                                        for s in seeds]) for m in ("mse", "rmse")} for mode in MODES}
              for name in ("pf", "kf", "ekf", "hold")}
    ratios = {label: _ratio(runs, seeds, a, b, mode, metric) for label, a, b, mode, metric in RATIOS}
    ratio_of_means = {}
    for label, a, b, mode, metric in RATIOS:
        ma = force[a][mode]["3d"][metric]["mean"]
        mb = force[b][mode]["3d"][metric]["mean"]
        ratio_of_means[label] = None if ma is None or not mb else ma / mb
    lockups = lockup_summary(runs, seeds)
    # the paper's ratio by whether the textbook EKF was locked in the window
    locked_seeds, free_seeds = set(), set()
    for s in seeds:
        r = runs.get("ekf-paper", SLAVE_PARTICLES, s)
        lk = ((r or {}).get("extras") or {}).get("master", {}).get("ekf", {}).get("lockup")
        if lk and lk["window_contact_ticks"]:
            (locked_seeds if lk["window_locked_ticks"] / lk["window_contact_ticks"] > 0.5 else free_seeds).add(s)
    by_lock = {}
    for label, seeds_sel in (("locked in the window", locked_seeds), ("not locked in the window", free_seeds)):
        by_lock[label] = {mode: _ratio(runs, seeds, "ekf-paper", "pf", mode, "mse", only=seeds_sel)
                          for mode in ("window", "one_step_window")}
        by_lock[label]["seeds"] = len(seeds_sel)
    delay_starts = [((runs.get("ref", SLAVE_PARTICLES, s) or {}).get("master", {}).get("predictors", {})
                     .get("hold", {}).get("delay_window") or {}).get("start_s") for s in seeds]
    return {"experiment": "pf-vs-ekf", "mode": "offline", "scenario": args.scenario, "preset": args.preset,
            "noise_reading": args.noise_reading, "seeds": seeds, "particles": SLAVE_PARTICLES,
            "runs": len(results), "force": force, "motion": motion, "ratios": ratios,
            "ratio_of_means": ratio_of_means, "lockups": lockups,
            "ekf_paper_ratio_by_lockup": by_lock, "checks": _truth_checks(runs, seeds, []),
            "delay_window_starts_s": delay_starts, "paper": PAPER_PF_EKF_WINDOW, "missing": failures,
            "run_info": info}


# ----------------------------------------------------------------------------- live (table2 --live)

#: Upper bound on one live run (start-up of four processes + the scenario + shutdown), s.
LIVE_RUN_TIMEOUT = 180


def _live_job(job: dict) -> dict:
    """One run over real processes and UDP: the demo without the recorder, its metrics.json."""
    import subprocess
    import tempfile
    cfg = job["config"]
    with tempfile.TemporaryDirectory(prefix="telepredict-live-") as tmp:
        argv = [sys.executable, "-m", "dashboards", "demo", "--no-record", "--out", tmp,
                "--seed", str(job["seed"]), "--particles", str(job["particles"]),
                "--scenario", cfg["scenario"], "--preset", cfg["preset"]]
        if cfg.get("duration"):
            argv += ["--duration", str(cfg["duration"])]
        t0 = time.perf_counter()
        p = subprocess.run(argv, capture_output=True, text=True, timeout=LIVE_RUN_TIMEOUT)
        if p.returncode != 0:
            tail = (p.stderr or p.stdout).strip().splitlines()[-5:]
            raise RuntimeError(f"live run failed ({p.returncode}): " + " | ".join(tail))
        (run_dir,) = [d for d in Path(tmp).iterdir() if d.is_dir()]
        res = json.loads((run_dir / "metrics.json").read_text())
    res["kind"], res["particles"], res["seed"] = "live", job["particles"], job["seed"]
    res["run_info"] = {"job_wall_s": time.perf_counter() - t0, "host": os.uname().nodename}
    return res


def _run_live(jobs, label):
    """Live runs one after another (sharing the cores would disturb each other's timing)."""
    import socket
    results, failures = [None] * len(jobs), []
    progress = sweep.Progress(label, len(jobs))
    t0 = time.perf_counter()
    for i, j in enumerate(jobs):
        try:
            results[i] = _live_job(j)
            progress.update(True)
        except Exception as exc:
            failures.append(sweep._failure(j, exc))
            progress.update(False)
    return results, failures, {"scheduler": "live (one run at a time)", "wall_time_s": time.perf_counter() - t0,
                               "client_host": socket.gethostname()}


def table2_live(args, counts, seeds) -> dict:
    """Live Table 2: every run at N on BOTH sides (the demo has one --particles), so here the
    force truth does change with N; the pairing by seed is looser than offline."""
    jobs = [{"kind": "live", "particles": n, "seed": s, "config": _base(args)} for n in counts for s in seeds]
    results, failures, info = run_jobs(jobs, args, "table2-live")
    runs = Runs([])
    for r in results:
        if r is not None:                     # a live run is every kind at its N
            for kind in ("ref", "force", "motion"):
                runs.by[(kind, r["particles"], r["seed"])] = r
    ref_n = SLAVE_PARTICLES if SLAVE_PARTICLES in counts else counts[0]
    for s in seeds:
        r = runs.get("live", ref_n, s) or runs.by.get(("ref", ref_n, s))
        runs.by[("ref", SLAVE_PARTICLES, s)] = r
    rows = [_row(runs, seeds, st, nm, n) for st, nm in T2_PFS for n in counts]
    rows += [_row(runs, seeds, st, nm, None) for st, nm in T2_FIXED if nm != "ekf-paper"]
    return {"experiment": "table2", "mode": "live", "scenario": args.scenario, "preset": args.preset,
            "noise_reading": "sensor", "seeds": seeds, "particles": counts, "slave_particles": "= N (live)",
            "runs": len(jobs), "rows": rows, "paired": _paired(runs, seeds, counts), "checks": {},
            "lockups": {}, "paper": {str(k): v for k, v in PAPER_TABLE2.items()}, "missing": failures,
            "run_info": info}


# ----------------------------------------------------------------------------- formatting

def _ci(e: dict | None, k: float = 1.0, digits: int = 3) -> str:
    if not e or e.get("mean") is None:
        return "–"
    m = e["mean"] * k
    if e.get("ci") is None:
        return f"{m:.{digits}g}"
    return f"{m:.{digits}g} ± {e['ci'] * k:.2g}"


def _seed_text(res) -> str:
    s = res["seeds"]
    return f"seeds {s[0]}–{s[-1]} ({len(s)})" if s else "no seeds"


def _missing_text(res) -> str:
    miss = res.get("missing") or []
    if not miss:
        return "All runs completed."
    lines = [f"**{len(miss)} run(s) failed and are missing from the statistics** (the rest completed):", ""]
    lines += [f"- {m['job']}: {m['error']}" for m in miss[:50]]
    if len(miss) > 50:
        lines.append(f"- … and {len(miss) - 50} more (results.json, `missing`)")
    return "\n".join(lines)


def _noise_text(reading: str) -> str:
    return {"sensor": "noise reading *sensor* (the scenario's centred Gamma(2, 1/3 mm or N) sensor noise; "
                      "the filters assume Gaussian noise)",
            "paper": "noise reading *paper* (uncentred Gamma(2, 1/3 mm or N) on the data both sides send; the PFs "
                     "weight with that law exactly, the KF/EKF use its mean and variance only)",
            "paper-levy": "noise reading *paper-levy* (the same data; the Gamma as an accumulating state increment "
                          "per sample period in every filter's transition, Gaussian likelihood)"}[reading]


def table2_report(res: dict, out: Path) -> str:
    from dashboards.runs import figures
    live = res["mode"] == "live"
    fig = "table2-live.png" if live else "table2.png"
    info = res.get("run_info", {})
    lines = ["# Table 2 reproduced: error vs number of particles", "",
             f"{res['runs']} {res['mode']} runs, {_seed_text(res)}, particle counts {res['particles']}, "
             f"{res['scenario']} scenario, {res['preset']} delay preset, {_noise_text(res['noise_reading'])}; "
             f"{info.get('wall_time_s', 0):.0f} s wall time. Mean ± 95 % Student-t CI over seeds. "
             "*x* = the first axis only (the paper's 'Axis 1'); *3-D* = Euclidean error of the tip position "
             "or force vector. MSE in mm² and N², RMSE in mm and mN.", ""]
    if live:
        lines += ["Live runs: the demo has one `--particles` for both sides, so the force truth changes with N "
                  "here, and the seed fixes the operator, noise and delays but not the scheduling.", ""]
    else:
        lines += [f"The **force** rows vary the master's particle count (its `pf` and `pf_contact`); the slave "
                  f"stays at {res['slave_particles']}, so every N sees the same force truth. The **motion** rows "
                  "vary the slave's PF; the motion truth is the operator's. KF, EKF, `ekf-paper` and hold-last "
                  "do not depend on N (one row each). " + _check_text(res), ""]
    for stream in ("motion", "force"):
        mu, mk = MSE_UNIT[stream]
        ru, rk = RMSE_UNIT[stream]
        for g, gname in (("x", "Axis 1 (x)"), ("3d", "3-D")):
            lines += [f"## {stream.capitalize()}, {gname}", "",
                      f"| predictor | N | one-step MSE ({mu}) | one-step RMSE ({ru}) | full-delay MSE ({mu}) "
                      f"| full-delay RMSE ({ru}) |" + (" paper (mm / mN) |" if g == "x" else ""),
                      "|---|---|---|---|---|---|" + ("---|" if g == "x" else "")]
            for r in res["rows"]:
                if r["stream"] != stream:
                    continue
                n = r["particles"]
                cells = [_ci(r[mode][g]["mse"], mk) + " | " + _ci(r[mode][g]["rmse"], rk) for mode in MODES]
                paper = ""
                if g == "x":
                    p = res["paper"].get(str(n)) if r["predictor"] == "pf" else None
                    paper = f" {p[0 if stream == 'motion' else 1]} |" if p else " – |"
                lines.append(f"| {r['predictor']} | {n if n is not None else 'any'} | " + " | ".join(cells) + " |"
                             + paper)
            lines.append("")
    lines += [f"![paired change from {res['paired']['base']} particles]({fig})", "",
              _table2_verdict(res), "", _paired_table(res)]
    if res.get("lockups"):
        lines += ["", _lockup_text(res["lockups"])]
    lines += ["", "## Runs", "", _missing_text(res)]
    figures.table2_change(res, out / fig)
    return "\n".join(lines) + "\n"


def _check_text(res) -> str:
    c = res.get("checks") or {}
    if not c:
        return ""
    if c.get("hold_identical_in_every_run_of_a_seed"):
        return ("Checked: hold-last scores identically in every run of a seed, so all the runs of a seed share "
                "one truth.")
    return ("**Warning: hold-last differs between runs of one seed** (the truth moved with N): "
            + ", ".join(c.get("differs", [])[:10]))


def _find_change(res, stream, name, mode, group, metric, n):
    for c in res["paired"]["changes_percent"]:
        if (c["stream"], c["predictor"], c["mode"], c["group"], c["metric"], c["particles"]) == \
                (stream, name, mode, group, metric, n):
            return c
    return None


def _table2_verdict(res: dict) -> str:
    counts = res["particles"]
    last = counts[-1]
    base = res["paired"]["base"]
    out = ["## What reproduces", ""]
    paper = {"motion": (2.824, 2.680), "force": (192.5, 179.7)}
    for stream in ("motion", "force"):
        a, b = paper[stream]
        pchg = (b - a) / a * 100
        for mode in MODES:
            parts = []
            for metric in ("mse", "rmse"):
                c = _find_change(res, stream, "pf", mode, "x", metric, last)
                if c is None or c["mean"] is None:
                    continue
                shape = ("falls" if c["resolved"] and c["mean"] < 0 else
                         "rises" if c["resolved"] else "does not change measurably")
                parts.append(f"{metric.upper()} {shape} ({c['mean']:+.1f} ± {c['ci'] or 0:.1f} %)")
            if parts:
                out.append(f"- {stream} PF, Axis 1, {MODE_NAME[mode]}, {base} → {last} particles: "
                           + "; ".join(parts) + ".")
        out.append(f"  The paper: {a} → {b} ({pchg:+.1f} %) in a figure it calls MSE but gives in "
                   f"{'mm' if stream == 'motion' else 'mN'}, i.e. an RMS-type error; if it were an MSE, its RMSE "
                   f"change would be about {((b / a) ** 0.5 - 1) * 100:+.1f} %.")
    out.append("- Percentages are per metric: a change in MSE is about twice the change in RMSE "
               "(MSE = RMSE²); never compare one with the other.")
    return "\n".join(out)


def _paired_table(res: dict) -> str:
    pr = res["paired"]
    counts = [n for n in res["particles"][1:]]
    lines = [f"## Change from {pr['base']} particles, paired by seed (%, mean ± 95 % CI; * = resolved)", ""]
    for metric in ("mse", "rmse"):
        lines += [f"### {metric.upper()}", "", "| error | " + " | ".join(str(n) for n in counts) + " |",
                  "|---|" + "---|" * len(counts)]
        for stream, name in T2_PFS:
            for mode in MODES:
                for g in GROUPS:
                    cells = []
                    for n in counts:
                        c = _find_change(res, stream, name, mode, g, metric, n)
                        cells.append("–" if not c or c["mean"] is None else
                                     f"{c['mean']:+.1f} ± {c['ci'] or 0:.1f}{' *' if c['resolved'] else ''}")
                    label = f"{stream} {name} {'Axis 1' if g == 'x' else '3-D'} {mode.replace('_', '-')}"
                    lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _lockup_text(lk: dict) -> str:
    lines = ["## Lock-ups of the EKFs on force", "",
             f"A *contact* is an interval where the true force on x (the wall normal) stays at |f_x| ≥ {CONTACT_N:g} N "
             f"for at least {CONTACT_MIN_S:g} s. A predictor is *locked through* a contact when its full-delay "
             f"estimate stays at |f̂_x| < {LOCK_N:g} N at every 1 kHz tick from the contact's start plus the run's "
             "largest delay (when the contact's first samples have surely arrived) to its end: it renders 0 N "
             "while the slave presses. A run has a lock-up when its predictor is locked through at least one contact.", "",
             "*Time at ~0 N in contact*: per run, the time within contacts (after their start plus the largest "
             "delay) at which the estimate is below that level, including partial lock-ups that end before the "
             "contact does. *Window share*: the part of the 3.0–3.5 s window's contact (counted from its start plus "
             "the largest delay) during which the estimate is at ~0 N.", "",
             "| predictor | runs with a lock-up | rate (95 % CI) | contacts missed / contacts "
             "| time at ~0 N in contact per run (s) | window share at ~0 N |", "|---|---|---|---|---|---|"]
    for name, v in lk.items():
        lines.append(f"| {name} | {v['runs_locked']} / {v['runs']} | {_ci(v['rate'], 100)} % "
                     f"| {v['contacts_missed']} / {v['contacts']} | {_ci(v['locked_in_contact_s'])} "
                     f"| {_ci(v['window_locked_fraction'], 100)} % |")
    return "\n".join(lines)


def pf_vs_ekf_report(res: dict, out: Path) -> str:
    info = res.get("run_info", {})
    mu, mk = MSE_UNIT["force"]
    ru, rk = RMSE_UNIT["force"]
    lines = ["# PF vs EKF on force (paper Fig. 6)", "",
             f"{res['runs']} offline runs, {_seed_text(res)}, {res['particles']} particles, {res['scenario']} "
             f"scenario, {res['preset']} delay preset, {_noise_text(res['noise_reading'])}; "
             f"{info.get('wall_time_s', 0):.0f} s wall time. Mean ± 95 % Student-t CI over seeds, 3-D force error "
             "(Axis 1 in results.json). The paper reports 'MSE' 198 (PF) vs 846 (EKF) mN in 3.0–3.5 s (ratio ≈ 4.3) "
             f"with loose units; here MSE ({mu}) and RMSE ({ru}) side by side, in both modes. *own delay window*: "
             "each run's own 0.5 s window of largest mean delay (starts: "
             + _starts_text(res["delay_window_starts_s"]) + ").", "",
             "`ekf` is the fair EKF (the hinge smoothed to the noise scale, a floor on the latent force); "
             "`ekf-paper` is the paper's textbook EKF on the sharp hinge with no floor (`ekf_variant=\"paper\"` of the "
             "force model). "
             + _check_text(res), "",
             f"| force predictor | 3.0–3.5 s MSE one-step ({mu}) | 3.0–3.5 s MSE full ({mu}) "
             f"| 3.0–3.5 s RMSE one-step ({ru}) | 3.0–3.5 s RMSE full ({ru}) | own window MSE one-step ({mu}) "
             f"| own window MSE full ({mu}) | run RMSE one-step ({ru}) | run RMSE full ({ru}) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in res["force"].items():
        g = "3d"
        lines.append(f"| {name} | {_ci(r['one_step_window'][g]['mse'], mk)} | {_ci(r['window'][g]['mse'], mk)} "
                     f"| {_ci(r['one_step_window'][g]['rmse'], rk)} | {_ci(r['window'][g]['rmse'], rk)} "
                     f"| {_ci(r['one_step_delay_window'][g]['mse'], mk)} | {_ci(r['delay_window'][g]['mse'], mk)} "
                     f"| {_ci(r['one_step'][g]['rmse'], rk)} | {_ci(r['full'][g]['rmse'], rk)} |")
    lines += ["", "![PF vs EKF in 3.0–3.5 s](fig6.png)", "", "## Ratios", "",
              "*per seed*: the ratio in each run, then its mean ± 95 % CI over seeds; *of the means*: the ratio "
              "of the two mean errors above (as one would read the paper's 846 / 198).", "",
              "| ratio | per seed, mean ± CI | of the means |", "|---|---|---|"]
    for label, r in res["ratios"].items():
        rm = res["ratio_of_means"].get(label)
        lines.append(f"| {label} | {_ci(r)} | {'–' if rm is None else f'{rm:.3g}'} |")
    lines += ["", _pf_ekf_verdict(res), "", _lockup_text(res["lockups"]), "",
              "| ekf-paper / PF 3.0–3.5 s MSE, by the textbook EKF's state in the window | seeds | full delay "
              "| one-step |", "|---|---|---|---|"]
    for label, v in res["ekf_paper_ratio_by_lockup"].items():
        lines.append(f"| {label} (> 50 % of the window's contact at ~0 N) | {v['seeds']} | {_ci(v['window'])} "
                     f"| {_ci(v['one_step_window'])} |" if label.startswith("locked") else
                     f"| {label} | {v['seeds']} | {_ci(v['window'])} | {_ci(v['one_step_window'])} |")
    lines += ["", "| motion predictor (slave) | run RMSE one-step (mm) | run RMSE full delay (mm) |", "|---|---|---|"]
    for name, m in res["motion"].items():
        lines.append(f"| {name} | {_ci(m['one_step']['rmse'], 1e3)} | {_ci(m['full']['rmse'], 1e3)} |")
    lines += ["", "## Runs", "", _missing_text(res)]
    return "\n".join(lines) + "\n"


def _starts_text(starts) -> str:
    s = [x for x in starts if x is not None]
    if not s:
        return "–"
    vals, counts = np.unique(np.round(s, 1), return_counts=True)
    top = sorted(zip(counts, vals), reverse=True)[:4]
    return ", ".join(f"{v:.1f} s in {c}" for c, v in top) + f" of {len(s)} runs"


def _pf_ekf_verdict(res) -> str:
    def judge(r):
        if r["mean"] is None or r["ci"] is None:
            return "undetermined"
        if r["mean"] - r["ci"] > 1:
            return "the PF beats it"
        if r["mean"] + r["ci"] < 1:
            return "it beats the PF"
        return "not distinguishable from the PF"
    rt = res["ratios"]
    parts = []
    for label in ("EKF / PF, 3.0–3.5 s MSE, one-step", "EKF / PF, 3.0–3.5 s MSE, full delay",
                  "ekf-paper / PF, 3.0–3.5 s MSE, one-step", "ekf-paper / PF, 3.0–3.5 s MSE, full delay"):
        parts.append(f"{label}: {_ci(rt[label])} ({judge(rt[label])})")
    return "**Verdict** (paper ≈ 4.3): " + "; ".join(parts) + "."


# ----------------------------------------------------------------------------- CLI

EXAMPLES = """examples:
  python -m dashboards experiment table2 --seeds 50                # Table 2 on seeds 200-249
  python -m dashboards experiment pf-vs-ekf --seeds 100 --noise-reading paper
  python -m dashboards experiment figures --seed 200 --out figs/   # fig3.png ... fig6.png
  dask scheduler --port 8786 &  dask worker tcp://HOST:8786 --nworkers 2 --nthreads 1 &
  python -m dashboards experiment table2 --seeds 200 --scheduler tcp://HOST:8786
"""


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m dashboards experiment", description=__doc__, epilog=EXAMPLES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("name", choices=["table2", "pf-vs-ekf", "figures", "stability"],
                   help="stability: the closed-loop experiment (python -m dashboards experiment stability --help)")
    p.add_argument("--seeds", type=runtime.positive_int, default=20, help="seeds per configuration (default 20)")
    p.add_argument("--first-seed", type=runtime.nonnegative_int, default=FIRST_SEED,
                   help=f"first evaluation seed (default {FIRST_SEED}: calibration used 100-105)")
    p.add_argument("--seed", type=runtime.nonnegative_int, default=FIRST_SEED, help=f"figures: the seed (default {FIRST_SEED})")
    p.add_argument("--particles", type=runtime.particles_arg, nargs="+", default=None,
                   help="table2: the master's (force) and the slave's (motion) particle counts "
                        "(default 100 200 300 400 500; 'kld' for KLD-adaptive)")
    p.add_argument("--out", default=None, help="output directory (default runs/<experiment>-<stamp>)")
    p.add_argument("--jobs", type=runtime.positive_int, default=os.cpu_count() or 1,
                   help="local worker processes (default: all cores)")
    p.add_argument("--scheduler", type=sweep.check_scheduler, default=None, metavar="tcp://HOST:PORT",
                   help="send the runs to this Dask scheduler (dask scheduler / dask worker) instead of local "
                        "processes; the numbers are the same")
    p.add_argument("--scenario", default="lee2010")
    p.add_argument("--preset", default="lee2010")
    p.add_argument("--duration", type=runtime.positive_float, default=None, help="seconds per run (default scenario's)")
    p.add_argument("--noise-reading", choices=NOISE_READINGS, default="sensor",
                   help="how the paper's Gamma(2, 3) noise enters (docs/results/noise-reading.md): sensor (default), paper "
                        "(uncentred on the data; PF exact law, KF/EKF moments), paper-levy (as an accumulating "
                        "state increment)")
    p.add_argument("--live", action="store_true",
                   help="table2: run every configuration over real processes and UDP (python -m dashboards demo "
                        "--no-record), one after another, instead of the offline driver; ~10 s a run")
    a = p.parse_args(argv)
    if a.particles is None:
        a.particles = [100, 200, 300, 400, 500]
    if len(a.particles) != len(set(a.particles)):
        p.error("--particles: each count once")
    if a.name == "table2" and len(a.particles) < 2:
        p.error("table2 needs at least two particle counts (the first is the base of the paired changes)")
    if a.name != "table2" and a.particles != [100, 200, 300, 400, 500]:
        p.error(f"--particles applies to table2 only ({a.name} runs {SLAVE_PARTICLES})")
    if a.live and (a.name != "table2" or a.scheduler or a.noise_reading != "sensor"):
        p.error("--live runs table2 only, on this machine, with the sensor noise reading")
    return a


def run(argv=None) -> int:
    args = parse_args(argv)
    cfg = OfflineConfig(scenario=args.scenario, preset=args.preset, noise_reading=args.noise_reading)
    check_config(cfg)                                           # before any output exists
    from dashboards.runs.offline import _noise_reading
    from master.scenario import load_scenario
    runtime.checked(_noise_reading, load_scenario(args.scenario), cfg)   # the noise reading fits the scenario
    client = sweep.connect(args.scheduler) if args.scheduler else None   # an unreachable scheduler: exit 2, no output
    try:
        out = Path(args.out or f"runs/{args.name}-{time.strftime('%Y%m%d-%H%M%S')}")
        out.mkdir(parents=True, exist_ok=True)
        if args.name == "figures":
            from dashboards.runs import figures
            written = figures.paper_figures(args, out)
            print("written: " + ", ".join(str(p) for p in written))
            return 0
        if args.name == "table2":
            res = table2(args, client)
            md = table2_report(res, out)
        else:
            res = pf_vs_ekf(args, client)
            from dashboards.runs import figures
            written = figures.paper_figures(args, out, only=("fig6",), seed=res["seeds"][0])
            md = pf_vs_ekf_report(res, out)
        runtime.write_json(str(out / "results.json"), res)
        (out / "report.md").write_text(md)
        print(md)
        print(f"written: {out / 'report.md'}, {out / 'results.json'}")
        return 0
    finally:
        if client is not None:
            client.close()


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["stability"]:           # the closed-loop experiment has its own options
        from dashboards.runs import stability
        return stability.main(argv[1:])
    return runtime.main_guard(run, argv)


if __name__ == "__main__":
    sys.exit(main())
