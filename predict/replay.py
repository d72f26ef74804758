"""Replay tool: run any predictor over a user's CSV of time-stamped, late samples (formats: docs/predict.md)."""
from __future__ import annotations

import argparse
import csv
import math
import pathlib

import numpy as np

from . import FILTERS, make
from .models import MODELS, GammaNoise, GaussianNoise


class ReplayError(ValueError):
    """Bad input file or option: printed as one line, exit status 2."""


def add_arguments(ap: argparse.ArgumentParser):
    ap.add_argument("input", help="CSV with header: sample_time,arrival_time,value (or value_* columns)")
    ap.add_argument("--filter", default="pf", choices=FILTERS)
    ap.add_argument("--model", default="motion", choices=sorted(MODELS))
    ap.add_argument("--particles", default="200", help="integer or 'kld'")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=1000.0, help="output ticks per second")
    ap.add_argument("--input", dest="u", default=None, help="CSV time,value: undelayed known input (contact: own position)")
    ap.add_argument("--out", required=True, help="output CSV time,prediction")
    ap.add_argument("--one-step", action="store_true",
                    help="paper's x(k-n+1|k-n): predict one sample period past the newest sample instead of at the tick")
    ap.add_argument("--step", type=float, default=None, help="sample period for --one-step (default: median spacing)")
    ap.add_argument("--obs-noise", default=None, metavar="gaussian:SIGMA | gamma:SHAPE:SCALE[:literal]",
                    help="measurement-noise law of the likelihood")
    ap.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                    help="model parameter, e.g. q=2.0, sigma=0.3, side=-1,0,0 (repeatable)")


def _num(s: str):
    parts = [float(x) for x in s.split(",")]
    return parts[0] if len(parts) == 1 else tuple(parts)


def parse_noise(spec: str):
    f = spec.split(":")
    try:
        if f[0] == "gaussian" and len(f) == 2:
            return GaussianNoise(float(f[1]))
        if f[0] == "gamma" and len(f) in (3, 4) and (len(f) == 3 or f[3] == "literal"):
            return GammaNoise(float(f[1]), float(f[2]), centred=len(f) == 3)
    except ValueError as e:
        raise ReplayError(f"--obs-noise {spec!r}: {e}") from None
    raise ReplayError(f"--obs-noise {spec!r}: expected gaussian:SIGMA or gamma:SHAPE:SCALE[:literal]")


def read_table(path, need: tuple[str, ...]):
    """(columns dict, value matrix) from a CSV with a header; value columns are 'value' or 'value*'."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise ReplayError(f"{path}: no such file")
    with p.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ReplayError(f"{path}: empty file (need a header {','.join(need)},value)")
    head = [h.strip() for h in rows[0]]
    missing = [c for c in need if c not in head]
    vcols = [i for i, h in enumerate(head) if h == "value"] or [i for i, h in enumerate(head) if h.startswith("value")]
    if missing or not vcols:
        raise ReplayError(f"{path}: header {head} lacks {missing + ([] if vcols else ['value'])}")
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    if not body:
        raise ReplayError(f"{path}: no data rows")
    idx = [head.index(c) for c in need] + vcols
    try:
        a = np.array([[float(r[i]) for i in idx] for r in body])
    except (ValueError, IndexError) as e:
        raise ReplayError(f"{path}: bad row ({e}); every row needs numeric {','.join(need)},value") from None
    if not np.isfinite(a[:, :len(need)]).all():
        raise ReplayError(f"{path}: non-finite time stamps")
    return {c: a[:, i] for i, c in enumerate(need)}, a[:, len(need):]


def _interp(ut, uv, t):
    return np.stack([np.interp(t, ut, uv[:, j]) for j in range(uv.shape[1])], axis=-1)


def replay(args) -> int:
    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise ReplayError(f"--rate must be > 0, got {args.rate}")
    cols, vals = read_table(args.input, ("sample_time", "arrival_time"))
    dim = vals.shape[1]
    params = {}
    for kv in args.param:
        k, sep, v = kv.partition("=")
        if not sep:
            raise ReplayError(f"--param {kv!r}: expected KEY=VALUE")
        try:
            params[k.strip()] = _num(v)
        except ValueError:
            raise ReplayError(f"--param {kv!r}: value must be a number or comma list") from None
    if args.obs_noise:
        params["obs_noise"] = parse_noise(args.obs_noise)
    particles = args.particles if args.particles == "kld" else None
    if particles is None:
        try:
            particles = int(args.particles)
        except ValueError:
            raise ReplayError(f"--particles must be an integer or 'kld', got {args.particles!r}") from None
    try:
        p = make(args.filter, model=args.model, particles=particles, seed=args.seed, dim=dim, **params)
    except ValueError as e:
        raise ReplayError(str(e)) from None
    st, at = cols["sample_time"], cols["arrival_time"]
    order = np.argsort(at, kind="stable")
    usamp = utick = None
    t0, t1 = at.min(), at.max()
    ticks = t0 + np.arange(int(math.floor((t1 - t0) * args.rate + 1e-9)) + 1) / args.rate
    if args.u is not None:
        uc, uv = read_table(args.u, ("time",))
        if uv.shape[1] != dim:
            raise ReplayError(f"{args.u}: {uv.shape[1]} value columns, {args.input} has {dim}")
        s = np.argsort(uc["time"], kind="stable")
        usamp, utick = _interp(uc["time"][s], uv[s], st), _interp(uc["time"][s], uv[s], ticks)
    elif args.model == "contact":
        raise ReplayError("--model contact needs --input U.csv (the receiver's own position)")
    step = args.step
    if args.one_step and step is None:
        d = np.diff(np.unique(st))
        step = float(np.median(d)) if d.size else 1.0 / args.rate
    out = np.empty((ticks.size, dim))
    j = 0
    try:
        for i, t in enumerate(ticks):
            while j < order.size and at[order[j]] <= t:
                r = order[j]
                p.observe(st[r], vals[r], None if usamp is None else usamp[r])
                j += 1
            u = None if utick is None else utick[i]
            tt = (p.last_sample_time + step) if (args.one_step and p.last_sample_time is not None) else t
            out[i] = p.predict(tt, u)
    except ValueError as e:
        raise ReplayError(str(e)) from None
    head = ["time"] + (["prediction"] if dim == 1 else [f"prediction_{k}" for k in range(dim)])
    try:
        with open(args.out, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(head)
            for t, row in zip(ticks, out):
                w.writerow([repr(float(t))] + [repr(float(x)) for x in row])
    except OSError as e:
        raise ReplayError(f"cannot write {args.out}: {e.strerror}") from None
    return ticks.size
