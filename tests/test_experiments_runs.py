"""What the experiments rely on: the sweep's runs share one truth per seed, the paper's EKF and the
paper's noise reading are what they say, lock-ups are detected, and the figures are written."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

import predict
from dashboards.runs import experiments, figures, sweep
from dashboards.runs.offline import OfflineConfig, build_cores
from predict.models import GammaNoise

ARGS = SimpleNamespace(scenario="lee2010", duration=1.0, preset="lee2010", noise_reading="sensor")


def _run(job):
    return sweep.run_job(job)


@pytest.fixture(scope="module")
def ref():
    return _run(experiments.ref_job(ARGS, 207))


def test_force_and_motion_sweeps_at_200_equal_the_reference_run(ref):
    """So table2 reads N = 200 from the reference run, and every N sees the same truth."""
    force = _run(experiments.force_job(ARGS, 200, 207))
    motion = _run(experiments.motion_job(ARGS, 200, 207))
    for name in ("pf_contact", "pf", "hold"):
        assert force["master"]["predictors"][name] == ref["master"]["predictors"][name]
    for name in ("pf", "hold"):
        assert motion["slave"]["predictors"][name] == ref["slave"]["predictors"][name]
    other = _run(experiments.force_job(ARGS, 100, 207))
    assert other["master"]["predictors"]["hold"] == ref["master"]["predictors"]["hold"]
    assert other["master"]["predictors"]["pf"] != ref["master"]["predictors"]["pf"]


def test_paper_ekf_run_shares_the_truth_and_only_the_ekf_differs(ref):
    paper = _run(experiments.paper_ekf_job(ARGS, 207))
    assert paper["master"]["predictors"]["hold"] == ref["master"]["predictors"]["hold"]
    assert paper["master"]["predictors"]["pf_contact"] == ref["master"]["predictors"]["pf_contact"]
    assert paper["master"]["predictors"]["ekf"] != ref["master"]["predictors"]["ekf"]
    assert "lockup" in paper["extras"]["master"]["ekf"]
    assert set(paper["run_info"]) >= {"wall_time_s", "host", "pid"} and "wall_time_s" not in paper


def test_paper_ekf_variant_is_the_sharp_hinge_without_floor():
    fair = predict.make("ekf", model="force", dim=3, side=(-1, 0, 0))
    paper = predict.make("ekf", model="force", dim=3, side=(-1, 0, 0), ekf_variant="paper")
    assert paper.model.eps == 0.05 and np.all(np.isneginf(paper.model._lo))
    assert fair.model.eps == pytest.approx(0.5) and fair.model._lo[0] == pytest.approx(-1.0)
    with pytest.raises(ValueError, match="ekf_variant"):
        predict.make("ekf", model="force", ekf_variant="textbook")
    with pytest.raises(ValueError, match="give neither"):
        predict.make("ekf", model="force", ekf_variant="paper", ekf_floor=1.0)


def test_paper_noise_reading_gives_every_filter_the_uncentred_gamma_law():
    sc, master, slave = build_cores(OfflineConfig(noise_reading="paper", duration=0.1, calibrate=False))
    assert not sc.noise_motion.centred and not sc.noise_force.centred
    assert slave.cfg.force_noise.mean == pytest.approx(2 * sc.noise_force.scale)
    for name in ("pf_contact", "pf", "kf", "ekf"):
        law = master.bank.predictors[name].model.obs_noise
        assert isinstance(law, GammaNoise) and not law.centred and law.scale == sc.noise_force.scale
    assert master.replica._predictor.model.obs_noise == slave.bank.predictors["pf"].model.obs_noise
    ekf = master.bank.predictors["ekf"]
    assert ekf.model.obs_mean == pytest.approx(2 / 3, rel=1e-4)        # the EKF: the law's moments
    _, m2, _ = build_cores(OfflineConfig(noise_reading="paper-levy", duration=0.1, calibrate=False))
    assert isinstance(m2.bank.predictors["pf"].model.state_noise, GammaNoise)
    with pytest.raises(ValueError, match="noise reading"):
        build_cores(OfflineConfig(noise_reading="sensors"))


def test_default_noise_reading_leaves_the_models_alone():
    _, master, slave = build_cores(OfflineConfig(duration=0.1, calibrate=False))
    assert master.cfg.model_params is not None and "obs_noise" not in master.cfg.model_params["force"]
    assert slave.bank.predictors["pf"].model.state_noise is None


def test_lockup_detection():
    t = np.arange(0, 2.0, 1e-3)
    truth = np.zeros((t.size, 3))
    truth[(t > 0.5) & (t < 1.5), 0] = -4.0
    locked = np.zeros_like(truth)
    tracking = truth.copy()
    series = {"master": {"truth": (t, truth), "full/locked": (t, locked), "full/tracking": (t, tracking)},
              "slave": {"truth": (t, truth)}, "delay_down": np.full(t.size, 0.1)}
    res = {"master": {"predictors": {}}, "slave": {"predictors": {}}}
    ex = experiments.analyse_series(res, series)
    assert len(ex["contacts"]) == 1
    assert ex["master"]["locked"]["lockup"]["contacts_missed"] and not ex["master"]["tracking"]["lockup"]["contacts_missed"]
    assert ex["master"]["locked"]["lockup"]["locked_in_contact_s"] == pytest.approx(0.9, abs=0.01)


def test_mean_ci_is_student_t():
    ci = experiments.mean_ci([1.0, 2.0, 3.0])
    assert ci["mean"] == 2.0 and ci["ci"] == pytest.approx(4.302653 * 1.0 / math.sqrt(3), rel=1e-5)
    assert experiments.mean_ci([None, float("nan")])["n"] == 0


def test_paper_figures_are_written(tmp_path):
    args = SimpleNamespace(**{**vars(ARGS), "duration": None, "seed": 207})
    paths = figures.paper_figures(args, tmp_path)
    assert [p.name for p in paths] == ["fig3.png", "fig4.png", "fig5.png", "fig6.png"]
    for p in paths:
        assert p.stat().st_size > 20_000 and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
