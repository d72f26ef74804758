"""slave.core pieces that need no processes."""
import math

import numpy as np
import pytest

from slave.core import SlaveConfig, SlaveCore, TipTracking


def test_tip_tracking_scores_free_space_and_overall_at_the_nearest_tick():
    tr = TipTracking()
    for k in range(100):                                   # tip at x = t, in contact from t = 0.05 s
        t = k * 1e-3
        tr.on_tick(t, np.array([t, 0.0, 0.0, 0.0]), in_contact=t >= 0.05)
    tr.on_truth(0.0104, [0.0100 + 0.003, 0.0, 0.004])      # nearest tick 0.010: error (3, 0, 4) mm -> 5 mm
    tr.on_truth(0.0700, [0.0700, 0.012, 0.0])              # in contact: 12 mm, overall only
    tr.on_truth(5.0, [0.0, 0.0, 0.0])                      # after the kept ticks: ignored
    s = tr.summary()
    assert s["free_n"] == 1 and s["all_n"] == 2
    assert s["free_rmse_m"] == pytest.approx(0.005, abs=1e-9)
    assert s["all_rmse_m"] == pytest.approx(math.sqrt((0.005 ** 2 + 0.012 ** 2) / 2), abs=1e-9)


def test_no_truth_gives_no_tracking_figure():
    assert TipTracking().summary()["free_rmse_m"] is None


def test_unknown_feedforward_is_refused():
    with pytest.raises(ValueError, match="feedforward"):
        SlaveCore(SlaveConfig(feedforward="psychic"))


def _reach(skip=lambda k: False):
    """A slave (kf) following a delayed 4 cm reach at 50 Hz, ticked every ms except where ``skip(k)``
    (a live process running late); returns {tick: tip} and every force sample's time."""
    from master.operator import min_jerk
    slave = SlaveCore(SlaveConfig(predictor="kf", predictors=("kf",)))
    home = np.array(slave.world.state.tip, dtype=float)
    goal = home + np.array([0.0, 0.04, 0.0, 0.0])
    pending, tips, sample_times = [], {}, []
    for k in range(900):
        now = k * 1e-3
        if k % 20 == 0:
            pending.append((now, home + (goal - home) * float(min_jerk(min(1.0, now / 0.8))[0])))
        if skip(k):
            continue
        while pending and pending[0][0] + 0.06 <= now:
            t_s, pose = pending.pop(0)
            slave.on_motion(t_s, now, pose)
        slave.tick(now)
        sample_times += [t for t, *_ in slave.missed_samples] + [now]
        tips[k] = np.array(slave.state.tip[:3])
    return tips, sample_times, slave


def test_a_late_tick_steps_the_arm_over_every_period_it_missed():
    """A tick 3 ms after the last steps the world three times, the command interpolated: the arm keeps
    real time (its tip stays within 0.5 mm of an on-time run's, where 0.24 was measured; one step per
    tick leaves it 3.7 mm off) and the sensor's samples stay on the 1 ms grid."""
    on_time, grid, _ = _reach()
    late, times, slave = _reach(skip=lambda k: 300 <= k < 600 and k % 3 != 0)
    moved = max(np.linalg.norm(on_time[k] - on_time[0]) for k in on_time)
    worst = max(np.linalg.norm(late[k] - on_time[k]) for k in late)
    assert moved > 0.03 and worst < 5e-4
    assert slave.late_periods == 200
    assert np.allclose(times, grid, atol=1e-9)
