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
