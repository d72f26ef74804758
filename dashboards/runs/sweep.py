"""Running many seeded offline runs: on local processes, or on a Dask cluster (``--scheduler``).

A *job* is a plain dict (picklable, JSON-friendly)::

    {"kind": "ref", "particles": 200, "seed": 201, "config": {OfflineConfig fields}, "analyse": True}

``run_job`` runs it (``dashboards.runs.offline.run``) and returns the run's result without its
series, with everything that is not a function of the seed (its wall time, host, process) moved
under ``run_info``. A sweep is therefore identical wherever it runs: a local process pool and a
Dask cluster give the same numbers (tests/test_experiments_dask.py starts a real scheduler and two
workers on loopback and checks it).

``run_sweep`` submits every job, prints progress with an ETA as the futures complete, and keeps
going when one fails: the failure names its job (kind, particle count, seed, configuration) and
the error, and the experiment's report lists what is missing.

On a cluster every worker needs this checkout and its venv (``uv sync --locked``: the same
numpy/numba builds, so that seeded runs agree to the last digit) and one thread per process
(an offline run holds the GIL): ``dask worker tcp://HOST:8786 --nworkers N --nthreads 1``.
"""
from __future__ import annotations

import os
import platform
import socket
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

from netem.link import runtime

#: How long to wait for a scheduler to answer before giving up, s.
CONNECT_TIMEOUT_S = 10.0


def job_label(job: dict) -> str:
    """``kind N=.. seed=..`` (the name a failure and the progress line use)."""
    return f"{job['kind']} N={job.get('particles')} seed={job['seed']}"


def run_job(job: dict) -> dict:
    """One offline run of ``job`` (module doc); series-based analyses when ``job['analyse']``."""
    from dashboards.runs.offline import OfflineConfig, run
    t0 = time.perf_counter()
    cfg = dict(job["config"])
    for side in ("master", "slave"):               # JSON/pickle turn tuples into lists: predictors are tuples
        if "predictors" in cfg.get(side, {}):
            cfg[side] = {**cfg[side], "predictors": tuple(cfg[side]["predictors"])}
    analyse = job.get("analyse", False)
    res = run(OfflineConfig(**cfg, keep_series=bool(analyse)))
    series = res.pop("series", None)
    if analyse:
        from dashboards.runs.experiments import analyse_series
        res["extras"] = analyse_series(res, series)
    wall = res.pop("wall_time_s", None)
    res["kind"], res["particles"], res["seed"] = job["kind"], job.get("particles"), job["seed"]
    res["run_info"] = {"wall_time_s": wall, "job_wall_s": time.perf_counter() - t0,
                       "tick_cost_us": res.pop("tick_cost_us", None),
                       "host": socket.gethostname(), "pid": os.getpid()}
    return res


def check_scheduler(text: str) -> str:
    """argparse type for ``--scheduler``: a Dask address ``tcp://HOST:PORT`` (or tls://, ucx://...)."""
    proto, sep, rest = text.partition("://")
    host, colon, port = rest.rpartition(":")
    if not (sep and proto.isalnum() and colon and host and port.isdigit() and 0 < int(port) < 65536):
        import argparse
        raise argparse.ArgumentTypeError(f"scheduler address must look like tcp://HOST:PORT, got {text!r}")
    return text


def connect(address: str):
    """A distributed.Client on ``address``; a scheduler that does not answer is a UsageError (one line)."""
    try:
        from distributed import Client
    except ImportError as exc:                      # pragma: no cover - a dependency of the project
        raise runtime.UsageError(f"--scheduler needs the 'distributed' package: {exc}") from None
    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise runtime.UsageError(f"cannot reach the Dask scheduler at {address}: {exc}") from None


class Progress:
    """``label: done/total runs, elapsed, ~ETA`` on stderr, from the completed futures."""

    def __init__(self, label: str, total: int, stream=sys.stderr):
        self.label, self.total, self.stream = label, total, stream
        self.t0 = time.perf_counter()
        self.done = self.failed = 0

    def update(self, ok: bool) -> None:
        self.done += 1
        self.failed += 0 if ok else 1
        el = time.perf_counter() - self.t0
        eta = el / self.done * (self.total - self.done)
        fail = f", {self.failed} failed" if self.failed else ""
        end = "\n" if self.done == self.total else ""
        print(f"\r{self.label}: {self.done}/{self.total} runs{fail}, {el:.0f} s elapsed, ~{eta:.0f} s left ",
              end=end, file=self.stream, flush=True)


def _failure(job: dict, exc: BaseException) -> dict:
    return {"job": job_label(job), "kind": job["kind"], "particles": job.get("particles"), "seed": job["seed"],
            "config": job["config"], "error": f"{type(exc).__name__}: {exc}"}


def run_sweep(jobs: list[dict], label: str, *, workers: int = 1, client=None) -> tuple[list, list, dict]:
    """Run ``jobs``; returns (results in job order, None where a job failed; failures; run_info).

    ``client`` (a distributed.Client) sends them to its cluster; otherwise ``workers`` local
    processes (1: in this process)."""
    results: list[dict | None] = [None] * len(jobs)
    failures: list[dict] = []
    progress = Progress(label, len(jobs))
    t0 = time.perf_counter()

    def collect(i, get):
        try:
            results[i] = get()
            progress.update(True)
        except Exception as exc:                    # the run failed: name it, keep going
            failures.append(_failure(jobs[i], exc))
            progress.update(False)
            print(f"\n{label}: {job_label(jobs[i])} failed: {type(exc).__name__}: {exc}", file=sys.stderr)

    if client is not None:
        from distributed import as_completed as dask_completed
        futures = [client.submit(run_job, j, pure=False, key=f"{label}-{i}-{job_label(j)}".replace(" ", "_"))
                   for i, j in enumerate(jobs)]
        index = {f.key: i for i, f in enumerate(futures)}
        for f in dask_completed(futures, loop=client.loop):
            collect(index[f.key], f.result)
        info = {"scheduler": client.scheduler_info().get("address"), "workers": _dask_workers(client)}
    elif workers <= 1:
        for i, j in enumerate(jobs):
            collect(i, lambda j=j: run_job(j))
        info = {"scheduler": "local", "workers": {"processes": 1}}
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(run_job, j): i for i, j in enumerate(jobs)}
            for f in as_completed(futures):
                collect(futures[f], f.result)
        info = {"scheduler": "local", "workers": {"processes": workers}}
    failures.sort(key=lambda f: (f["kind"], str(f["particles"]), f["seed"]))
    info.update(_timing(results, time.perf_counter() - t0))
    return results, failures, info


def _dask_workers(client) -> dict:
    info = client.scheduler_info(n_workers=-1) if _takes_n_workers(client) else client.scheduler_info()
    hosts: dict[str, int] = {}
    threads = 0
    for w in info.get("workers", {}).values():
        hosts[w.get("host", "?")] = hosts.get(w.get("host", "?"), 0) + 1
        threads += int(w.get("nthreads", 0))
    return {"processes": sum(hosts.values()), "threads": threads, "hosts": hosts}


def _takes_n_workers(client) -> bool:
    import inspect
    return "n_workers" in inspect.signature(client.scheduler_info).parameters


def _timing(results: list, wall: float) -> dict:
    runs = [r["run_info"] for r in results if r is not None]
    per_host: dict[str, int] = {}
    for r in runs:
        per_host[r["host"]] = per_host.get(r["host"], 0) + 1
    busy = sum(r["job_wall_s"] for r in runs)
    return {"wall_time_s": wall, "runs_done": len(runs), "run_time_sum_s": busy,
            "run_time_mean_s": busy / len(runs) if runs else None, "runs_per_host": per_host,
            "client_host": socket.gethostname(), "python": platform.python_version(),
            "started_at": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(time.time() - wall))}
