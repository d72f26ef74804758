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
    ap.add_argument("--obs-noise", default=None, metavar="gaussian:SIGMA | gamma:SHAPE:SCALE[:literal][:outliers=F]",
                    help="measurement-noise law of the likelihood")
    ap.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                    help="model parameter, e.g. q=2.0, sigma=0.3, side=-1,0,0 (repeatable; kept fixed)")
    ap.add_argument("--params", metavar="FILE.toml", default=None,
                    help="model parameters from a file (python -m predict fit writes one); kept fixed")
    ap.add_argument("--calibrate", choices=("auto", "off"), default="auto",
                    help="auto (default): learn the parameters not given from the samples as they arrive "
                         "(causal; predict/fit.py); off: the built-in defaults")


def _num(s: str):
    parts = [float(x) for x in s.split(",")]
    return parts[0] if len(parts) == 1 else tuple(parts)


def parse_noise(spec: str, what: str = "--obs-noise"):
    """A noise law from its spec (the classes' ``spec``): gaussian:SIGMA or
    gamma:SHAPE:SCALE[:literal][:outliers=F]."""
    f = spec.split(":")
    try:
        if f[0] == "gaussian" and len(f) == 2:
            return GaussianNoise(float(f[1]))
        if f[0] == "gamma" and len(f) >= 3:
            opts = f[3:]
            literal = "literal" in opts
            mix = [o for o in opts if o.startswith("outliers=")]
            if len(opts) == literal + len(mix) and len(mix) <= 1:
                return GammaNoise(float(f[1]), float(f[2]), centred=not literal,
                                  outliers=float(mix[0].partition("=")[2]) if mix else 0.0)
    except ValueError as e:
        raise ReplayError(f"{what} {spec!r}: {e}") from None
    raise ReplayError(f"{what} {spec!r}: expected gaussian:SIGMA or gamma:SHAPE:SCALE[:literal][:outliers=F]")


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
    body = [(n, r) for n, r in enumerate(rows[1:], start=2) if any(c.strip() for c in r)]
    if not body:
        raise ReplayError(f"{path}: no data rows")
    idx = [head.index(c) for c in need] + vcols
    try:
        a = np.array([[float(r[i]) for i in idx] for _, r in body])
    except (ValueError, IndexError) as e:
        raise ReplayError(f"{path}: bad row ({e}); every row needs numeric {','.join(need)},value") from None
    lines = np.array([n for n, _ in body])
    finite = np.isfinite(a).all(axis=1)            # a non-finite time or value: dropped and counted
    a, lines = a[finite], lines[finite]
    if a.shape[0] == 0:
        raise ReplayError(f"{path}: no row with finite times and values")
    return {c: a[:, i] for i, c in enumerate(need)}, a[:, len(need):], {"dropped_nonfinite": int((~finite).sum()),
                                                                        "lines": lines}


def _interp(ut, uv, t):
    return np.stack([np.interp(t, ut, uv[:, j]) for j in range(uv.shape[1])], axis=-1)


def load_params(path) -> dict:
    """Model parameters from a TOML file (numbers, lists of numbers; ``python -m predict fit``'s output)."""
    import tomllib
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except OSError as e:
        raise ReplayError(f"--params {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise ReplayError(f"--params {path}: not TOML ({e})") from None
    raw = raw.get("params", {k: v for k, v in raw.items() if k != "model"})   # fit's layout, or all at the top
    out = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items() if not isinstance(v, dict)}
    if isinstance(out.get("obs_noise"), str):
        out["obs_noise"] = parse_noise(out["obs_noise"], f"--params {path}: obs_noise")
    return out


def load_model_params(paths) -> dict:
    """{model: params} from ``python -m predict fit`` files (each names its model), for a process's
    --params: the same structure as the cores' model_params. ReplayError names a bad file."""
    import tomllib
    out: dict = {}
    for path in paths or ():
        try:
            with open(path, "rb") as fh:
                model = tomllib.load(fh).get("model")
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ReplayError(f"--params {path}: {e}") from None
        if model not in ("motion", "force", "contact"):
            raise ReplayError(f"--params {path}: needs a top-level model = \"motion\" | \"force\" | \"contact\" "
                              "(python -m predict fit writes it)")
        out.setdefault(model, {}).update(load_params(path))
    return out


def with_param_files(defaults: dict, paths) -> dict:
    """``defaults`` ({model: params}, the cores' model_params) with each file's model overridden."""
    return {**defaults, **{m: {**defaults.get(m, {}), **p} for m, p in load_model_params(paths).items()}}


def stream(args) -> tuple[dict, np.ndarray, dict]:
    """The input CSV, checked: sample and arrival times, values, and what was dropped."""
    cols, vals, info = read_table(args.input, ("sample_time", "arrival_time"))
    early = np.nonzero(cols["arrival_time"] < cols["sample_time"])[0]
    if early.size:
        r = int(early[0])
        raise ReplayError(f"{args.input}: line {int(info['lines'][r])}: arrival_time {float(cols['arrival_time'][r])!r} "
                          f"is before sample_time {float(cols['sample_time'][r])!r} (a sample cannot arrive before it "
                          f"was taken: are the two columns swapped, or the clocks offset?)")
    return cols, vals, info


def replay(args) -> dict:
    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise ReplayError(f"--rate must be > 0, got {args.rate}")
    cols, vals, info = stream(args)
    dim = vals.shape[1]
    params = load_params(args.params) if args.params else {}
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
    calibrate = args.calibrate == "auto" and args.filter != "hold"
    try:
        p = make(args.filter, model=args.model, particles=particles, seed=args.seed, dim=dim, calibrate=calibrate,
                 **params)
    except ValueError as e:
        raise ReplayError(str(e)) from None
    st, at = cols["sample_time"], cols["arrival_time"]
    order = np.argsort(at, kind="stable")
    usamp = utick = None
    t0, t1 = at.min(), at.max()
    ticks = t0 + np.arange(int(math.floor((t1 - t0) * args.rate + 1e-9)) + 1) / args.rate
    if args.u is not None:
        uc, uv, _ = read_table(args.u, ("time",))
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
                u_r = None if usamp is None else usamp[r]
                if calibrate:
                    p.observe(st[r], vals[r], u_r, arrival=at[r])
                else:
                    p.observe(st[r], vals[r], u_r)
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
    out_info = {"rows": int(ticks.size), "dropped_nonfinite": info["dropped_nonfinite"]}
    if calibrate:
        out_info["fitted"] = p.params
    return out_info


def fit_main(args) -> int:
    """``python -m predict fit``: the parameters, as TOML that ``--params`` takes."""
    import sys
    from . import fit
    try:
        cols, vals, info = stream(args)
        t, a = cols["sample_time"], cols["arrival_time"]
        if args.model == "contact":
            if args.u is None:
                raise ReplayError("--model contact needs --input U.csv (the receiver's own position)")
            uc, uv, _ = read_table(args.u, ("time",))
            if uv.shape[1] != vals.shape[1]:
                raise ReplayError(f"{args.u}: {uv.shape[1]} value columns, {args.input} has {vals.shape[1]}")
            s = np.argsort(uc["time"], kind="stable")
            got = fit.fit_contact(vals, _interp(uc["time"][s], uv[s], t))
        elif args.model == "force":
            got = fit.fit_force(t, vals, a)
        else:
            got = fit.fit_dynamics(t, vals, a)
    except ReplayError as e:
        print(f"predict fit: error: {e}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"predict fit: error: {args.input}: {e}", file=sys.stderr)
        return 2
    print(f"# python -m predict fit {args.input} --model {args.model}: {len(t)} samples"
          + (f", {info['dropped_nonfinite']} non-finite rows dropped" if info["dropped_nonfinite"] else ""))
    print(f'model = "{args.model}"')
    print("[params]")
    for k, v in got.items():
        if k == "prediction_rmse":
            print(f"# prediction RMSE at this stream's delays: {v:.4g}")
        elif k in fit.SELECTION_KEYS:
            continue
        elif k == "sign":
            print(f"# sensor sign {v:+.0f}: {'force on the tip' if v > 0 else 'force by the tip'}")
        elif v is None:
            continue
        elif k == "obs_noise":
            print(f"# the sensor noise is skewed: a Gamma law of shape {v.shape:.3g} (skewness {2 / math.sqrt(v.shape):.2f})")
            print(f'{k} = "{v.spec}"')
        elif isinstance(v, tuple):
            print(f"{k} = [{', '.join('nan' if math.isnan(x) else repr(float(x)) for x in v)}]")
        else:
            print(f"{k} = {float(v)!r}")
    return 0
