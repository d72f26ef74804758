"""The offline driver: master, network and slave stepped together in simulated time.

The same cores as the live processes (master.core, slave.core) and the same
netem delay/loss paths as the proxy (netem.proxy.impair.make_paths), but no sockets
and no clock: datagrams wait in two queues until their departure time. One
clock serves both sides (offset 0). Deterministic for a seed and far faster
than real time, so experiments run on it; tests check it agrees with live runs.
"""
from __future__ import annotations

import argparse
import dataclasses
import heapq
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dashboards.viz.report import hold_ratios
from master.core import MasterConfig, MasterCore
from master.scenario import load_scenario
from netem.link import runtime
from netem.proxy.impair import make_paths
from slave.core import SlaveConfig, SlaveCore
from netem.link.stats import delay_stats

#: Bytes on the wire of one motion / force datagram (header + values + truth), for rate limits.
MOTION_BYTES = 120
FORCE_BYTES = 112
MODEL_BYTES = 128
MODEL = object()                         # marks the slave's model announcements among the force samples


@dataclass
class OfflineConfig:
    """One offline run: the scenario, seed and network, the settings both sides share, and each
    side's own overrides of the config its scenario implies (MasterConfig / SlaveConfig fields)."""
    scenario: str = "lee2010"
    seed: int = 0
    duration: float | None = None          # default: the scenario's
    preset: str | None = "lee2010"
    up: str | None = None
    down: str | None = None
    both: str | None = None
    shared: bool = False
    noise: bool = True                      # the scenario's sensor noise on/off
    keep_series: bool = False               # return the full logs (figures)
    particles: int | str = 200              # both sides (override one in master/slave)
    slave_predictor: str = "pf"             # the slave's, and the master's replica of it
    master_predictor: str = "pf_contact"
    command_blend: float = 0.02             # both sides must agree (slave/command.py)
    model_params: dict | None = None        # None: the calibrated defaults (predict/defaults.py)
    master: dict = field(default_factory=dict)   # e.g. {"predictors": ("hold",), "contact_input": "position"}
    slave: dict = field(default_factory=dict)    # e.g. {"predictors": ("pf", "hold"), "feedforward": "model"}
    noise_reading: str = "sensor"           # how the paper's Gamma(2, 3) enters: NOISE_READINGS below
    calibrate: bool = False                 # both sides' predictors learn their parameters from the stream,
                                            # inline (predict/selfcal.py); the slave announces its model
    epoch: float = 0.0                      # simulated time of the delay processes' and traces' time 0


#: The readings of the paper's Gamma noise (docs/results/noise-reading.md):
#: "sensor"     the scenario's (centred) Gamma sensor noise; the filters assume Gaussian noise (the default);
#: "paper"      the same Gamma uncentred (one-sided, mean shape*scale) on the data both sides send, and every
#:              filter told the law: the PFs weight with it exactly, the KF/EKF use its mean and variance;
#: "paper-levy" the same data; the Gamma as the paper's equations put it, an (accumulating) state increment
#:              of the filters' transition per sample period, with a Gaussian likelihood.
NOISE_READINGS = ("sensor", "paper", "paper-levy")


def _noise_reading(sc, cfg: OfflineConfig):
    """(scenario, model_params) for ``cfg.noise_reading``: the scenario's noise and the filters' laws."""
    if cfg.noise_reading not in NOISE_READINGS:
        raise ValueError(f"noise reading must be one of {list(NOISE_READINGS)}, got {cfg.noise_reading!r}")
    if cfg.noise_reading == "sensor":
        return sc, cfg.model_params
    from predict import defaults
    from predict.models import GammaNoise, GaussianNoise
    specs = {"motion": sc.noise_motion, "force": sc.noise_force}
    for name, spec in specs.items():
        if not (spec.enabled and spec.law == "gamma"):
            raise ValueError(f"noise reading {cfg.noise_reading!r} needs the scenario's {name} noise to be "
                             f"an enabled Gamma law")
    specs = {k: dataclasses.replace(v, centred=False) for k, v in specs.items()}
    sc = dataclasses.replace(sc, noise_motion=specs["motion"], noise_force=specs["force"])
    base = cfg.model_params or defaults.MODELS
    law = {k: GammaNoise(v.shape, v.scale, centred=False) for k, v in specs.items()}
    params = {k: dict(v) for k, v in base.items()}
    if cfg.noise_reading == "paper":
        for model, stream in (("motion", "motion"), ("force", "force"), ("contact", "force")):
            params.setdefault(model, {}).setdefault("obs_noise", law[stream])
    else:       # paper-levy: per-sample Gamma increments of the latent signal, Gaussian likelihood of its sd
        for model, stream, step in (("motion", "motion", 1.0 / sc.motion_rate), ("force", "force", 1.0 / sc.force_rate)):
            params.setdefault(model, {}).setdefault("state_noise", law[stream])
            params[model].setdefault("step", step)
            params[model].setdefault("obs_noise", GaussianNoise(law[stream].var ** 0.5))
    return sc, params


def check_config(cfg: OfflineConfig) -> None:
    """A bad scenario or netem spec as a UsageError (one line, exit 2) before any run or output."""
    runtime.checked(load_scenario, cfg.scenario)
    if cfg.model_params:
        from predict.models import make_model
        for model, params in cfg.model_params.items():
            runtime.checked(make_model, model, dim=3, **params)
    try:
        make_paths(preset=cfg.preset, up=cfg.up, down=cfg.down, both=cfg.both, shared=cfg.shared, seed=0)
    except (ValueError, KeyError) as exc:
        raise runtime.UsageError(str(exc)) from None


def build_cores(cfg: OfflineConfig):
    sc = load_scenario(cfg.scenario)
    if cfg.duration is not None and cfg.duration > sc.duration:   # unroll the operator's path further
        sc = dataclasses.replace(sc, duration=float(cfg.duration))
    sc, model_params = _noise_reading(sc, cfg)
    common = dict(particles=cfg.particles, seed=cfg.seed, command_blend=cfg.command_blend,
                  model_params=model_params, record_series=cfg.keep_series, calibrate=cfg.calibrate)
    master = MasterCore(sc, MasterConfig.from_scenario(
        sc, noise=cfg.noise, **{**common, "predictor": cfg.master_predictor,
                                "slave_predictor": cfg.slave_predictor, **cfg.master}))
    slave = SlaveCore(SlaveConfig.from_scenario(
        sc, noise=cfg.noise, **{**common, "predictor": cfg.slave_predictor, **cfg.slave}))
    return sc, master, slave


def run(cfg: OfflineConfig) -> dict:
    """Run one scenario offline; returns {"master": summary, "slave": summary, ...}."""
    wall0 = time.perf_counter()
    sc, master, slave = build_cores(cfg)
    up, down = make_paths(preset=cfg.preset, up=cfg.up, down=cfg.down, both=cfg.both,
                          shared=cfg.shared, seed=cfg.seed, epoch=cfg.epoch)
    duration = float(cfg.duration if cfg.duration is not None else sc.duration)
    dt = master.cfg.dt
    n_ticks = int(round(duration / dt))
    master.operator.tabulate(dt)        # tick k evaluates the operator at k * dt - t0, t0 = 0: on the grid
    to_slave: list = []
    to_master: list = []
    seq = 0
    sent = {"motion": 0, "force": 0}
    got = {"motion": 0, "force": 0}
    delays = {"up": [], "down": []}
    echo = None                        # forward delay of the newest motion sample the slave has
    cost_ns = np.zeros((n_ticks, 2), dtype=np.int64)     # each tick's master and slave core time
    clock = time.perf_counter_ns
    for k in range(n_ticks):
        now = k * dt
        c0 = clock()
        while to_master and to_master[0][0] <= now:
            dep, _, t_s, vals, truth, fwd = heapq.heappop(to_master)
            if truth is MODEL:
                master.on_slave_model(vals)
                continue
            got["force"] += 1
            delays["down"].append(dep - t_s)
            master.on_force(t_s, dep, vals, truth)
            if fwd is not None:
                master.on_forward_delay(fwd)
        motion, _ = master.tick(now)
        c1 = clock()
        if motion is not None:
            sent["motion"] += 1
            for dep in up.process(now, MOTION_BYTES):
                seq += 1
                heapq.heappush(to_slave, (dep, seq, now, motion[0], motion[1]))
        c2 = clock()
        while to_slave and to_slave[0][0] <= now:
            dep, _, t_s, vals, truth = heapq.heappop(to_slave)
            got["motion"] += 1
            delays["up"].append(dep - t_s)
            slave.on_motion(t_s, dep, vals, truth)
            echo = dep - t_s           # what the link's echo fields tell the master (netem/link/session.py)
        f_sent, f_true, state = slave.tick(now)
        cost_ns[k] = c1 - c0, clock() - c2
        sent["force"] += 1
        for dep in down.process(now, FORCE_BYTES):
            seq += 1
            heapq.heappush(to_master, (dep, seq, now, f_sent, f_true, echo))
        model = slave.model_announcement(now)
        if model is not None:             # through the same path: it may be late, reordered or lost
            for dep in down.process(now, MODEL_BYTES):
                seq += 1
                heapq.heappush(to_master, (dep, seq, now, model, MODEL, None))

    m_sum, s_sum = master.summary(), slave.summary()
    m_sum["samples"] = {"sent": sent["motion"], "received": got["force"],
                        "lost": max(0, sent["force"] - got["force"])}
    s_sum["samples"] = {"sent": sent["force"], "received": got["motion"],
                        "lost": max(0, sent["motion"] - got["motion"])}
    m_sum["delay_ms"] = delay_stats(delays["down"])
    s_sum["delay_ms"] = delay_stats(delays["up"])
    result = {"mode": "offline", "scenario": sc.name, "seed": cfg.seed, "particles": cfg.particles,
              "duration_s": duration, "master": m_sum, "slave": s_sum,
              "wall_time_s": time.perf_counter() - wall0, "tick_cost_us": _tick_cost(cost_ns)}
    if cfg.keep_series:
        result["series"] = {"master": master.evaluator.series(), "slave": slave.evaluator.series(),
                            "delay_up": np.asarray(delays["up"]), "delay_down": np.asarray(delays["down"])}
    return result


def _tick_cost(cost_ns: np.ndarray) -> dict:
    """Per side, the core's time per 1 kHz tick (µs: median, p99, max): what the live loop must fit in a
    period (the shells add the link and telemetry)."""
    us = cost_ns / 1e3
    return {side: {"median": float(np.median(us[:, j])), "p99": float(np.percentile(us[:, j], 99)),
                   "max": float(us[:, j].max())} for j, side in enumerate(("master", "slave"))}


# ----------------------------------------------------------------------------- CLI

EXAMPLES = """examples:
  python -m dashboards offline --seed 3 --summary-json run.json      # one run, its figures
  python -m dashboards offline --up "delay 20ms 2ms" --down "delay 100ms 5ms"
  python -m dashboards offline --bench 3     # the speed benchmark: first run, then warm runs (median)
  python -m dashboards offline --seed 200 --seeds 10 --loop closed   # fresh seeds 200-209, the demo's loop:
                                             # each run's headline, then the contact PF / hold-last ratios
  python -m dashboards offline --seeds 5 --params contact.toml    # the same with your model parameters
  python -m dashboards offline --delays-from runs/demos-20261221-171500   # every live demo of a
                                             # `demo --seeds` again offline, on the delays it met
"""


def parse_args(argv):
    p = argparse.ArgumentParser(prog="python -m dashboards offline", description=__doc__, epilog=EXAMPLES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="lee2010", help="scenario name or TOML path (default lee2010)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--particles", type=runtime.particles_arg, default=200)
    p.add_argument("--duration", type=runtime.positive_float, default=None, help="seconds (default: the scenario's)")
    p.add_argument("--preset", default="lee2010", help="netem preset for both directions (default lee2010)")
    p.add_argument("--up", help="netem spec master -> slave (overrides --preset), e.g. 'delay 20ms 2ms'")
    p.add_argument("--down", help="netem spec slave -> master (overrides --preset)")
    p.add_argument("--no-noise", action="store_true", help="turn the scenario's sensor noise off")
    p.add_argument("--params", action="append", metavar="FILE.toml", default=None,
                   help="model parameters from `python -m predict fit` or written by hand (repeatable; each "
                        "file names its model), over the calibrated defaults, for both sides")
    runtime.add_calibrate_sides(p)
    p.add_argument("--loop", choices=("scenario", "open", "closed"), default="scenario",
                   help="closed: the rendered force acts on the operator's hand (the demo's loop); default: "
                        "the scenario's (lee2010: open, as in the paper)")
    p.add_argument("--seeds", type=int, default=1, metavar="N",
                   help="run seeds seed ... seed+N-1 and print the predictors' ratios to hold-last over them")
    p.add_argument("--summary-json", metavar="FILE", help="write the whole result here (with --seeds, every run's)")
    p.add_argument("--delays-from", metavar="RUN_DIR",
                   help="replay the network a live demo met (its proxy's recorded delays, aligned to its "
                        "master's start) with that run's seed, scenario, loop and calibration, and print its "
                        "live figures beside the offline ones; a `demo --seeds` directory does every run in it")
    p.add_argument("--bench", type=int, default=0, metavar="N",
                   help="time one first run and N warm runs (seeds seed+1 ... seed+N) and print the figures")
    a = p.parse_args(argv)
    if a.bench < 0:
        p.error("--bench must be >= 0")
    if a.seeds < 1:
        p.error("--seeds must be >= 1")
    if a.seeds > 1 and a.bench:
        p.error("--seeds and --bench do not combine (both run the seeds after --seed)")
    if a.delays_from and (a.seeds > 1 or a.bench or a.up or a.down):
        p.error("--delays-from takes the network, seed and loop from the live run: no --seeds, --bench, --up, --down")
    return a


def _config(a, seed: int) -> OfflineConfig:
    preset = None if (a.up or a.down) else a.preset
    master = {} if a.loop == "scenario" else {"closed_loop": a.loop == "closed"}
    master_calibrates, slave_calibrates = runtime.calibrating_sides(a.calibrate)
    return OfflineConfig(scenario=a.scenario, seed=seed, particles=a.particles, duration=a.duration,
                         preset=preset, up=a.up, down=a.down, noise=not a.no_noise,
                         calibrate=master_calibrates, slave={"calibrate": slave_calibrates},
                         master=master, model_params=a.model_params)


def _headline(r: dict) -> str:
    m, s = r["master"]["predictors"], r["slave"]["predictors"]
    tr = r["slave"]["arm"]["tracking"]
    return (f"{r['scenario']} seed {r['seed']}, {r['duration_s']:g} s simulated in {r['wall_time_s']:.2f} s: "
            f"motion RMSE pf {s['pf']['full']['rmse'] * 1e3:.2f} mm (hold {s['hold']['full']['rmse'] * 1e3:.2f}); "
            f"force RMSE pf_contact {m['pf_contact']['full']['rmse']:.3f} N (hold {m['hold']['full']['rmse']:.3f}); "
            f"tip vs hand in free space {tr['free_rmse_m'] * 1e3:.1f} mm")


def ratios_to_hold(runs) -> dict:
    """Per predictor, each run's full-delay RMSE over hold-last's (the master's force predictors that
    render, and the slave's motion PF)."""
    out = {}
    for side, names in (("master", ("pf_contact", "rls_contact")), ("slave", ("pf",))):
        per_run = [hold_ratios(x[side]) for x in runs]
        for name in names:
            if all(name in r for r in per_run):
                out[f"{side} {name}"] = [r[name] for r in per_run]
    return out


def motion_pf_to_kf(runs) -> list:
    """Each run's slave motion PF full-delay RMSE over its KF's, on the same samples (where the two share
    a linear-Gaussian model the KF is exact, so this is the PF's Monte Carlo cost); empty when the slave
    did not run both."""
    preds = [x["slave"]["predictors"] for x in runs]
    if not all("pf" in p and "kf" in p for p in preds):
        return []
    return [p["pf"]["full"]["rmse"] / p["kf"]["full"]["rmse"] for p in preds]


def live_network(run_dir: Path) -> dict:
    """What an offline run needs to meet the network a live demo met: the proxy's applied delays per
    datagram (netem.csv, both directions as traces) with their time 0 put at the master's start (the
    proxy's and the master's monotonic clocks, from netem.json and master.json), and the run's seed,
    scenario, loop and particle count, and its live result (metrics.json). Not replayed: loss (the
    traces carry delays) and the live hosts'
    own latency around the proxy (sender to proxy, its release, on to the receiver's tick: 1 ms median
    per hop, ~6 ms mean in all on this 2-core machine, docs/predict.md)."""
    try:
        netem = json.loads((run_dir / "netem.json").read_text())
        master = json.loads((run_dir / "master.json").read_text())
        metrics = json.loads((run_dir / "metrics.json").read_text())
    except (OSError, ValueError) as exc:
        raise runtime.UsageError(f"{run_dir} is not a complete demo run directory ({exc})") from None
    if "epoch_monotonic_s" not in netem or "t0_monotonic_s" not in master:
        raise runtime.UsageError(f"{run_dir}: its netem.json or master.json has no clock origin "
                                 "(recorded before 2026-12-21): rerun the demo")
    trace = f"trace {run_dir / 'netem.csv'}"
    return {"up": trace, "down": trace, "epoch": netem["epoch_monotonic_s"] - master["t0_monotonic_s"],
            "seed": int(master["seed"]), "scenario": master["scenario"], "particles": metrics["particles"],
            "closed_loop": bool(master.get("closed_loop", {}).get("closed", False)), "live": metrics,
            "calibrate": metrics.get("calibrate")}          # None: recorded before 2026-12-22


def _live_runs(path: str) -> list:
    """The run directories --delays-from names: one demo's, or every run of a ``demo --seeds`` directory."""
    root = Path(path)
    if (root / "demos.json").exists():
        return [root / r["run"] for r in json.loads((root / "demos.json").read_text())]
    return [root]


def _on_live_delays(a) -> dict:
    """--delays-from: each live run again offline on its own delays, beside its live figures."""
    import statistics
    pairs = []
    for run_dir in _live_runs(a.delays_from):
        net = live_network(run_dir)
        if net["calibrate"] is not None:        # who calibrated live calibrates here
            a = argparse.Namespace(**{**vars(a), "calibrate": net["calibrate"]})
        cfg = dataclasses.replace(_config(a, net["seed"]), preset=None, up=net["up"], down=net["down"],
                                  epoch=net["epoch"], scenario=net["scenario"], particles=net["particles"],
                                  master={"closed_loop": net["closed_loop"]})
        check_config(cfg)
        off = run(cfg)
        pairs.append({"run": run_dir.name, "live": ratios_to_hold([net["live"]]), "offline": ratios_to_hold([off]),
                      "offline_result": off})
        live, offline = pairs[-1]["live"], pairs[-1]["offline"]
        print(f"{run_dir.name} seed {net['seed']}: " + ", ".join(
            f"{name} live {live[name][0]:.3f} / offline {v[0]:.3f}" for name, v in offline.items()), flush=True)
    if len(pairs) > 1:
        for name in pairs[0]["offline"]:
            lv = statistics.mean(p["live"][name][0] for p in pairs)
            ov = statistics.mean(p["offline"][name][0] for p in pairs)
            print(f"{name} / hold-last over {len(pairs)} runs: live {lv:.3f}, offline on the same delays "
                  f"{ov:.3f} (paired difference {lv - ov:+.3f})")
    return {"pairs": pairs}


def run_cli(argv=None) -> int:
    import statistics
    a = parse_args(argv)
    from predict import defaults
    from predict.replay import with_param_files
    a.model_params = None if not a.params else runtime.checked(with_param_files, defaults.MODELS, a.params)
    if a.delays_from:
        runtime.write_json(a.summary_json, _on_live_delays(a))
        return 0
    cfg = _config(a, a.seed)
    check_config(cfg)
    r = run(cfg)
    print(_headline(r))
    if a.seeds > 1:
        runs = [r]
        for k in range(1, a.seeds):
            runs.append(run(_config(a, a.seed + k)))
            print(_headline(runs[-1]))
        ratios = ratios_to_hold(runs)
        seeds = f"seeds {a.seed}-{a.seed + a.seeds - 1}"
        for name, v in ratios.items():
            print(f"{name} / hold-last over {seeds}: mean {statistics.mean(v):.3f} (min {min(v):.3f}, max {max(v):.3f})")
        to_kf = motion_pf_to_kf(runs)
        if to_kf:
            print(f"slave pf / kf over {seeds}: mean {statistics.mean(to_kf):.4f} (min {min(to_kf):.4f}, "
                  f"max {max(to_kf):.4f})")
        r = {"runs": runs, "ratios_to_hold": ratios, "slave_pf_to_kf": to_kf}
    if a.bench:
        warm = []
        for k in range(1, a.bench + 1):
            w = run(_config(a, a.seed + k))
            warm.append(w["wall_time_s"])
        print(f"bench: first run (imports done, numba caches loading) {r['wall_time_s']:.3f} s; "
              f"warm median {statistics.median(warm):.3f} s over {a.bench} "
              f"({', '.join(f'{x:.3f}' for x in warm)}); target <= 2 s for 5 s of lee2010")
        for side, c in w["tick_cost_us"].items():
            print(f"bench: {side} core per tick (last warm run) median {c['median']:.0f} µs, p99 {c['p99']:.0f}, "
                  f"max {c['max']:.0f} (the live loop's period: 1000)")
        r["bench"] = {"first_s": r["wall_time_s"], "warm_s": warm, "warm_median_s": statistics.median(warm)}
    runtime.write_json(a.summary_json, r)
    return 0


def main(argv=None) -> int:
    return runtime.main_guard(run_cli, argv)
