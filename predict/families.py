"""Random families of delayed streams, and the harness that scores predictors on them.

The predictors' defaults and their self-calibration are judged here on scenes,
sensors and networks drawn at random, far wider than the lee2010 scenario they
were first calibrated on: motion of other amplitudes and speeds, with or without
tremor; contact with soft and stiff walls on either side of any axis, in either
sensor sign convention; sensor noise Gaussian or skewed (Gamma); delays from 40
to 250 ms with heavy tails; Bernoulli or bursty loss. Every draw comes from one
seed, so a figure is reproduced by its seed; the tests draw seeds the defaults
were never tuned on.

    python -m predict families --kind contact --seeds 3000 3011
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass

import numpy as np

from . import defaults, make
from .metrics import diff_noise_sd

TICK = 2e-3        # scored every 2 ms (the predictors run at the receiver's 1 kHz; 500 Hz is plenty to score)


@dataclass
class Stream:
    """One delayed stream: samples (t, y, arrival) of a true signal ``truth(t)``, an optional input."""
    t: np.ndarray
    y: np.ndarray
    arrival: np.ndarray
    truth: object            # callable t -> (n, dim)
    u: object = None         # callable t -> (n, dim): the receiver's own position (contact)
    info: dict | None = None


def _delays(rng, n, period) -> np.ndarray:
    """FIFO one-way delays: a floor plus a heavy-tailed, time-correlated excess."""
    floor = rng.uniform(0.03, 0.15)
    mean_excess = rng.uniform(0.01, 0.1)
    shape = rng.choice([1.5, 2.5, 5.0])                          # Pareto tails (1.5: very heavy)
    corr = max(1, int(rng.uniform(0.02, 0.3) / period))          # correlation over tens of ms
    raw = (rng.pareto(shape, n // corr + 2) + 1) * mean_excess * (shape - 1) / shape
    excess = np.interp(np.arange(n), np.arange(raw.size) * corr, raw)
    return np.minimum(floor + excess, 2.0)


def _keep(rng, n) -> np.ndarray:
    """Which samples survive: Bernoulli loss, or Gilbert-Elliott bursts."""
    if rng.random() < 0.5:
        return rng.random(n) >= rng.uniform(0, 0.05)
    p_bad, p_good = rng.uniform(0.001, 0.02), rng.uniform(0.1, 0.5)
    keep, bad = np.ones(n, bool), False
    for i in range(n):
        bad = (rng.random() < p_bad) if not bad else (rng.random() >= p_good)
        keep[i] = not bad
    return keep


def _min_jerk_path(rng, duration, amplitude, move_time, press_depth=None):
    """Waypoints every ~move_time s, joined by minimum-jerk segments (a reaching operator); with
    ``press_depth`` (m), a pressing one: alternately clear of a plane (0.6 .. 2 cm before it) and
    0.9 .. 1 ``press_depth`` beyond it."""
    times, points = [0.0], [-0.02 if press_depth else 0.0]
    while times[-1] < duration + 1:
        times.append(times[-1] + move_time * rng.uniform(0.5, 1.5) + rng.uniform(0, 0.5 * move_time))
        if press_depth:
            deep = len(points) % 2 == 1
            points.append(press_depth * rng.uniform(0.9, 1.0) if deep else -0.02 * rng.uniform(0.3, 1.0))
        else:
            points.append(rng.uniform(-amplitude, amplitude))
    times, points = np.array(times), np.array(points)

    def f(t):
        t = np.asarray(t, float)
        i = np.clip(np.searchsorted(times, t) - 1, 0, len(times) - 2)
        s = np.clip((t - times[i]) / (times[i + 1] - times[i]), 0, 1)
        return points[i] + (points[i + 1] - points[i]) * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
    return f


def motion_stream(seed: int, duration: float = 20.0, tremor_only: bool = False) -> Stream:
    """A 3-D reaching motion (or, with ``tremor_only``, a hand holding still with tremor), sampled at
    20-200 Hz by a sensor with Gaussian or skewed noise, through a heavy-tailed, lossy network.
    20 s by default, a short recording: on 8 s streams the causal fit's first seconds weigh more
    against a baseline tuned in hindsight (docs/predict.md#self-calibration)."""
    rng = np.random.default_rng(seed)
    amp = 0.0 if tremor_only else 10 ** rng.uniform(-2.5, -1)          # 3 mm .. 10 cm
    move = rng.uniform(0.3, 3.0)
    paths = [_min_jerk_path(rng, duration, amp, move) for _ in range(3)]
    trem_a = rng.uniform(2e-4, 2e-3) if (tremor_only or rng.random() < 0.5) else 0.0
    trem_f, trem_p = rng.uniform(6, 12, 3), rng.uniform(0, 2 * np.pi, 3)
    offset = rng.uniform(-0.1, 0.1, 3)

    def truth(t):
        t = np.asarray(t, float)
        return np.stack([offset[a] + paths[a](t) + trem_a * np.sin(2 * np.pi * trem_f[a] * t + trem_p[a])
                         for a in range(3)], -1)
    rate = rng.choice([20.0, 50.0, 100.0, 200.0])
    t = np.arange(0.0, duration, 1.0 / rate)
    sigma = 10 ** rng.uniform(-4.3, -2.7)                               # 0.05 .. 2 mm
    if rng.random() < 0.5:
        noise = rng.normal(0, sigma, (t.size, 3))
        law = "gaussian"
    else:                                                               # skewed: centred Gamma(2)
        noise = (rng.gamma(2.0, sigma / math.sqrt(2), (t.size, 3)) - 2 * sigma / math.sqrt(2))
        law = "gamma"
    y = truth(t) + noise
    d = _delays(rng, t.size, 1.0 / rate)
    keep = _keep(rng, t.size)
    arrival = np.maximum.accumulate(t + d)                              # FIFO
    return Stream(t[keep], y[keep], arrival[keep], truth,
                  info={"amplitude_m": amp, "move_s": move, "tremor_m": trem_a, "rate_hz": rate,
                        "sigma_m": sigma, "noise": law, "delay_mean_s": float(d.mean())})


def contact_stream(seed: int, duration: float = 8.0, stiffness: float | None = None,
                   sign: float | None = None) -> Stream:
    """A probe u pressing on a wall (soft to stiff) on a random side of a random axis, the force on
    the tip (sign +1) or by the tip (sign -1), sampled at 1 kHz with noise, delayed and lossy."""
    rng = np.random.default_rng(seed)
    axis = int(rng.integers(0, 3))
    side = rng.choice([-1.0, 1.0])
    k = stiffness if stiffness is not None else 10 ** rng.uniform(math.log10(50), math.log10(20000))
    sign = sign if sign is not None else rng.choice([-1.0, 1.0])
    depth_n = rng.uniform(2.0, 15.0)                                    # peak press, newtons
    wall = rng.uniform(-0.05, 0.05)
    press = _min_jerk_path(rng, duration, None, rng.uniform(0.5, 2.0), press_depth=depth_n / k)

    def u(t):
        t = np.asarray(t, float)
        out = np.zeros((t.size, 3)) + 0.01 * np.sin(2 * np.pi * 0.3 * t)[:, None] * (np.arange(3) != axis)
        out[:, axis] = wall + side * press(t)          # from clear of the wall to into it, back and forth
        return out

    def truth(t):
        pen = np.maximum(side * (u(t)[:, axis] - wall), 0.0)
        f = np.zeros((np.size(t), 3))
        f[:, axis] = -side * k * pen * sign
        return f
    t = np.arange(0.0, duration, 1e-3)
    sigma = rng.uniform(0.02, 0.3)
    y = truth(t) + rng.normal(0, sigma, (t.size, 3))
    d = _delays(rng, t.size, 1e-3)
    keep = _keep(rng, t.size)
    arrival = np.maximum.accumulate(t + d)
    in_contact = keep & (np.abs(truth(t)[:, axis]) > 6 * sigma)
    first = float(arrival[in_contact].min()) if in_contact.any() else math.inf
    return Stream(t[keep], y[keep], arrival[keep], truth, u,
                  info={"axis": axis, "side": side, "stiffness": k, "sign": sign, "sigma": sigma,
                        "peak_n": depth_n, "delay_mean_s": float(d.mean()), "first_contact_s": first})


def score(predictor, s: Stream, dims=slice(0, 3), warmup: float = 1.0) -> float:
    """Full-delay RMSE of ``predictor`` on ``s``: at each tick, predict the truth from what has arrived
    by then (the 3-D Euclidean error), after ``warmup`` seconds."""
    order = np.argsort(s.arrival, kind="stable")
    ticks = np.arange(s.arrival[order[0]], s.t[-1], TICK)
    truth = s.truth(ticks)[:, dims]
    uu = None if s.u is None else s.u(ticks)
    us = None if s.u is None else s.u(s.t)
    j, se, n = 0, 0.0, 0
    for i, now in enumerate(ticks):
        while j < order.size and s.arrival[order[j]] <= now:
            r = order[j]
            u_r = None if us is None else us[r]
            predictor.observe(s.t[r], s.y[r], u_r, arrival=s.arrival[r])
            j += 1
        if predictor.last_sample_time is None or now < warmup:
            continue
        est = predictor.predict(now, None if uu is None else uu[i])
        se += float(np.sum((est[dims] - truth[i]) ** 2))
        n += 1
    return math.sqrt(se / n)


def best_cv_kf(s: Stream, qs=None) -> tuple[float, float]:
    """(RMSE, q) of a constant-velocity KF whose q (and sigma, from the sensor) is grid-searched on the
    stream itself: the hand-tuned baseline a user would build."""
    sigma = diff_noise_sd(np.abs(np.diff(s.y, axis=0)), pooled=True)
    best = (math.inf, None)
    for q in qs if qs is not None else 10.0 ** np.arange(-6, 9, 1.0):
        r = score(make("kf", model="motion", dim=s.y.shape[1], q=q, sigma=sigma), s)
        best = min(best, (r, q))
    return best


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--kind", choices=("motion", "contact", "tremor"), default="motion")
    ap.add_argument("--seeds", type=int, nargs=2, default=(1000, 1009), metavar=("FIRST", "LAST"))
    ap.add_argument("--particles", type=int, default=200)
    ap.add_argument("--start", choices=("none", "defaults"), default="none",
                    help="what the calibrating PF begins with: nothing (the replay's way), or the calibrated "
                         "defaults the live master and slave begin with (predict/defaults.py)")
    ap.add_argument("--duration", type=_stream_seconds, default=None,
                    help=f"stream length in s, at least {MIN_DURATION:g} (default: the family's, motion and "
                         "tremor 20, contact 8)")


#: the shortest stream worth scoring: score() skips its first second (warm-up), and the delays come on top
MIN_DURATION = 2.0


def _stream_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= MIN_DURATION):
        raise argparse.ArgumentTypeError(f"need a duration of at least {MIN_DURATION:g} s, got {text}")
    return value


def run(a: argparse.Namespace) -> int:
    """Score the defaults on each seed of the family and print one line per seed and the summary."""
    rows = []
    length = {} if a.duration is None else {"duration": a.duration}
    model = "contact" if a.kind == "contact" else "motion"
    start = {"start": dict(defaults.MODELS[model])} if a.start == "defaults" else {}
    for seed in range(a.seeds[0], a.seeds[1] + 1):
        if a.kind == "contact":
            s = contact_stream(seed, **length)
            learned = s.info["first_contact_s"] + 1.0        # before the first contact, no wall is known
            if not math.isfinite(learned):
                print(f"seed {seed}: no contact in this stream")
                continue
            pf = score(make("pf", model="contact", dim=3, particles=a.particles, seed=seed, calibrate=True,
                            **start), s, warmup=learned)
            rls = score(make("rls", model="contact", dim=3), s, warmup=learned)
            hold = score(make("hold", dim=3), s, warmup=learned)
            rows.append((seed, pf / hold, s.info))
            print(f"seed {seed}: from 1 s after the first contact arrived: contact PF {pf:.3g} N, RLS hinge "
                  f"{rls:.3g} N, hold {hold:.3g} N; PF/hold {pf / hold:.2f}, RLS/hold {rls / hold:.2f}  {s.info}")
        else:
            s = motion_stream(seed, tremor_only=a.kind == "tremor", **length)
            pf = score(make("pf", model="motion", dim=3, particles=a.particles, seed=seed, calibrate=True, **start), s)
            hold = score(make("hold", dim=3), s)
            kf, q = best_cv_kf(s)
            rows.append((seed, pf / kf, s.info))
            print(f"seed {seed}: PF {pf * 1e3:.3g} mm, best CV-KF {kf * 1e3:.3g} mm (q {q:g}), hold "
                  f"{hold * 1e3:.3g} mm; PF/KF {pf / kf:.2f}, PF/hold {pf / hold:.2f}  {s.info}")
    if not rows:
        print(f"python -m predict families: no stream of seeds {a.seeds[0]}-{a.seeds[1]} had a contact",
              file=sys.stderr)
        return 2
    r = np.array([x[1] for x in rows])
    print(f"{a.kind}: ratio median {np.median(r):.2f}, max {r.max():.2f} over {len(r)} seeds")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m predict families", description=__doc__.split("\n")[0])
    add_arguments(ap)
    return run(ap.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
