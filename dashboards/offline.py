"""The offline driver: master, network and slave stepped together in simulated time.

The same cores as the live processes (master.core, slave.core) and the same
netem delay/loss paths as the proxy (netem.impair.make_paths), but no sockets
and no clock: datagrams wait in two queues until their departure time. One
clock serves both sides (offset 0). Deterministic for a seed and far faster
than real time, so experiments run on it; tests check it agrees with live runs.
"""
from __future__ import annotations

import dataclasses
import heapq
import time
from dataclasses import dataclass, field

import numpy as np

from master.core import MasterConfig, MasterCore
from master.scenario import load_scenario
from netem.impair import make_paths
from slave.core import SlaveConfig, SlaveCore
from dashboards.live import delay_stats

#: Bytes on the wire of one motion / force datagram (header + values + truth), for rate limits.
MOTION_BYTES = 120
FORCE_BYTES = 112


@dataclass
class OfflineConfig:
    scenario: str = "lee2010"
    seed: int = 0
    particles: int | str = 200
    duration: float | None = None          # default: the scenario's
    preset: str | None = "lee2010"
    up: str | None = None
    down: str | None = None
    both: str | None = None
    shared: bool = False
    slave_predictor: str = "pf"
    master_predictor: str = "pf_contact"
    noise: bool = True                      # the scenario's sensor noise on/off
    model_params: dict | None = None        # None: the cores' calibrated defaults
    keep_series: bool = False               # return the full logs (figures)
    slave_predictors: tuple[str, ...] | None = None    # subsets to run (default all)
    master_predictors: tuple[str, ...] | None = None
    command_blend: float = 0.02             # slave command smoothing (slave/command.py)
    feedforward: str = "auto"               # slave velocity feed-forward (slave/core.py)
    contact_input: str = "command"          # pf_contact's input (master/core.py)


def _params(cfg: OfflineConfig) -> dict:
    return {} if cfg.model_params is None else {"model_params": cfg.model_params}


def build_cores(cfg: OfflineConfig):
    sc = load_scenario(cfg.scenario)
    if cfg.duration is not None and cfg.duration > sc.duration:   # unroll the operator's path further
        sc = dataclasses.replace(sc, duration=float(cfg.duration))
    motion_noise = sc.noise["motion"].make() if cfg.noise else None
    force_noise = sc.noise["force"].make() if cfg.noise else None
    master = MasterCore(sc, MasterConfig(predictor=cfg.master_predictor, particles=cfg.particles,
                                         seed=cfg.seed, motion_period=1.0 / sc.motion_rate,
                                         force_period=1.0 / sc.force_rate, motion_noise=motion_noise,
                                         predictors=cfg.master_predictors, command_blend=cfg.command_blend,
                                         contact_input=cfg.contact_input, slave_predictor=cfg.slave_predictor,
                                         **_params(cfg)))
    slave = SlaveCore(SlaveConfig(scene=sc.scene, predictor=cfg.slave_predictor, particles=cfg.particles,
                                  seed=cfg.seed, motion_period=1.0 / sc.motion_rate,
                                  force_noise=force_noise, predictors=cfg.slave_predictors,
                                  command_blend=cfg.command_blend, feedforward=cfg.feedforward,
                                  **_params(cfg)))
    return sc, master, slave


def run(cfg: OfflineConfig) -> dict:
    """Run one scenario offline; returns {"master": summary, "slave": summary, ...}."""
    wall0 = time.perf_counter()
    sc, master, slave = build_cores(cfg)
    up, down = make_paths(preset=cfg.preset, up=cfg.up, down=cfg.down, both=cfg.both,
                          shared=cfg.shared, seed=cfg.seed)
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
    for k in range(n_ticks):
        now = k * dt
        while to_master and to_master[0][0] <= now:
            dep, _, t_s, vals, truth, fwd = heapq.heappop(to_master)
            got["force"] += 1
            delays["down"].append(dep - t_s)
            master.on_force(t_s, dep, vals, truth)
            if fwd is not None:
                master.on_forward_delay(fwd)
        motion, _ = master.tick(now)
        if motion is not None:
            sent["motion"] += 1
            for dep in up.process(now, MOTION_BYTES):
                seq += 1
                heapq.heappush(to_slave, (dep, seq, now, motion[0], motion[1]))
        while to_slave and to_slave[0][0] <= now:
            dep, _, t_s, vals, truth = heapq.heappop(to_slave)
            got["motion"] += 1
            delays["up"].append(dep - t_s)
            slave.on_motion(t_s, dep, vals, truth)
            echo = dep - t_s           # what the link's echo fields tell the master (netem/link.py)
        f_sent, f_true, state = slave.tick(now)
        sent["force"] += 1
        for dep in down.process(now, FORCE_BYTES):
            seq += 1
            heapq.heappush(to_master, (dep, seq, now, f_sent, f_true, echo))

    m_sum, s_sum = master.summary(), slave.summary()
    m_sum["samples"] = {"sent": sent["motion"], "received": got["force"],
                        "lost": max(0, sent["force"] - got["force"])}
    s_sum["samples"] = {"sent": sent["force"], "received": got["motion"],
                        "lost": max(0, sent["motion"] - got["motion"])}
    m_sum["delay_ms"] = delay_stats(delays["down"])
    s_sum["delay_ms"] = delay_stats(delays["up"])
    result = {"mode": "offline", "scenario": sc.name, "seed": cfg.seed, "particles": cfg.particles,
              "duration_s": duration, "master": m_sum, "slave": s_sum,
              "wall_time_s": time.perf_counter() - wall0}
    if cfg.keep_series:
        result["series"] = {"master": master.evaluator.series(), "slave": slave.evaluator.series(),
                            "delay_up": np.asarray(delays["up"]), "delay_down": np.asarray(delays["down"])}
    return result
