"""predict.evaluation: the online, bounded scorer equals the brute-force computation on the
same rows, scores one-step predictions exactly at their own times, and stays bounded."""
from __future__ import annotations

import numpy as np
import pytest

from predict.evaluation import PAPER_WINDOW, StreamEvaluator
from predict.metrics import WindowNoiseSd, diff_noise_sd, errors


def _run(keep=8192, seed=0):
    rng = np.random.default_rng(seed)
    ev = StreamEvaluator(["a", "b"], dim=2, groups={"all": slice(0, 2), "x": slice(0, 1)}, keep=keep,
                         record=True, origin=0.0)
    ticks = np.arange(0, 5.0, 1e-3)
    truth_t = np.sort(rng.uniform(0.01, 4.99, 300))          # 50-ish Hz, off the tick grid
    delay = 0.05 + 0.1 * (truth_t > 3.0) * (truth_t < 3.6)   # a bump of delay in 3.0-3.6 s
    arrive = truth_t + delay
    f = lambda t: np.stack([np.sin(t), np.cos(3 * t)], -1)
    pa, pb = f(ticks) + 0.01, f(ticks) * 1.1
    k = 0
    one = []
    for i, t in enumerate(ticks):
        ev.add_predictions(t, {"a": pa[i], "b": pb[i]})
        while k < len(truth_t) and arrive[k] <= t:           # truths arrive late, in order
            est = {"a": f(truth_t[k]) + 0.2, "b": f(truth_t[k]) - 0.3}
            one.append(est)
            ev.add_truth(truth_t[k], f(truth_t[k]), arrival=arrive[k], one_step=est)
            k += 1
    return ev, ticks, (pa, pb), truth_t[:k], f(truth_t[:k]), one


def test_online_scores_equal_the_brute_force_ones():
    ev, ticks, (pa, pb), tt, tv, one = _run()
    sc = ev.scores()
    for name, pred, off in (("a", pa, 0.2), ("b", pb, -0.3)):
        est = pred[np.searchsorted(ticks, tt, side="right") - 1]     # the newest tick at or before each truth
        want = errors(est, tv)
        got = sc[name]["full"]
        assert got["n"] == want["n"] == len(tt)
        assert got["mse"] == pytest.approx(want["mse"], rel=1e-12)
        assert got["mae"] == pytest.approx(want["mae"], rel=1e-12)
        assert got["x"]["mse"] == pytest.approx(errors(est[:, :1], tv[:, :1])["mse"], rel=1e-12)
        inside = (tt >= PAPER_WINDOW[0]) & (tt <= PAPER_WINDOW[1])
        assert sc[name]["window"]["mse"] == pytest.approx(errors(est[inside], tv[inside])["mse"], rel=1e-12)
        # one-step: scored exactly at each target time (a constant offset: exactly |off|*sqrt(2))
        assert sc[name]["one_step"]["rmse"] == pytest.approx(abs(off) * np.sqrt(2), rel=1e-12)
        assert sc[name]["one_step"]["n"] == len(tt)


def test_the_largest_delay_window_is_found():
    ev, *_ = _run()
    start, end = ev.delay_window()
    assert 3.0 <= start and end <= 3.6 + 1e-9 and end - start == pytest.approx(0.5)
    assert ev.scores()["a"]["delay_window"]["start_s"] == start


def test_memory_is_bounded_by_the_ring_and_old_truths_are_counted():
    ev = StreamEvaluator(["a"], dim=1, keep=100, origin=0.0)
    for k in range(10_000):
        ev.add_predictions(k * 1e-3, {"a": [0.0]})
    ev.add_truth(1.0, [1.0])                  # 9 s old: beyond the ring of 100 ticks
    ev.add_truth(9.95, [1.0])
    assert ev.unscored == 1 and ev.scores()["a"]["full"]["n"] == 1
    assert ev._ring_t.size == 100


def test_a_truth_newer_than_the_last_tick_is_scored_at_the_next():
    """Delay under one tick: the truth waits for the tick at its own time, if one comes."""
    ev = StreamEvaluator(["a"], dim=1, origin=0.0)
    ev.add_predictions(0.0, {"a": [0.0]})
    ev.add_truth(0.001, [2.0])                # arrives before the tick at 1 ms has predicted
    assert ev.scores()["a"]["full"]["n"] == 0
    ev.add_predictions(0.001, {"a": [2.0]})
    s = ev.scores()["a"]["full"]
    assert s["n"] == 1 and s["mae"] == pytest.approx(0.0)


def test_a_truth_is_scored_against_the_estimate_in_force_at_its_time():
    """Between ticks, and across ticks a late loop skipped, the estimate is the newest tick's at or before
    the truth's time (what the receiver was using then), never one made after it."""
    ev = StreamEvaluator(["a"], dim=1, origin=0.0)
    for t, v in ((0.000, 0.0), (0.001, 1.0), (0.005, 9.0)):     # ticks 2-4 ms were skipped
        ev.add_predictions(t, {"a": [v]})
    for t in (0.0015, 0.003, 0.0049):
        ev.add_truth(t, [1.0])                                  # all in force from the 1 ms tick: error 0
    ev.add_truth(0.005, [8.0])                                  # the 5 ms tick's own: error 1
    s = ev.scores()["a"]["full"]
    assert s["n"] == 4 and s["mae"] == pytest.approx(0.25) and s["mse"] == pytest.approx(0.25)


@pytest.mark.parametrize("window", [7, 8])
def test_window_noise_sd_is_the_batch_estimate_of_the_newest_rows(window):
    """Row by row, the running estimate equals diff_noise_sd of the newest `window` rows exactly (odd and
    even windows, ties from a quantised sensor included), and a Gaussian's comes out near its sd."""
    rng = np.random.default_rng(3)
    rows = np.abs(np.round(rng.normal(0, 1, (60, 2)), 1))
    w = WindowNoiseSd(2, window)
    for i, r in enumerate(rows):
        w.add(r.tolist())
        assert w.sd() == diff_noise_sd(rows[max(0, i + 1 - window): i + 1]).tolist()
    big = WindowNoiseSd(1, 4000)
    x = rng.normal(0, 0.3, 4001)
    for d in np.abs(np.diff(x)):
        big.add([d])
    assert big.sd()[0] == pytest.approx(0.3, rel=0.05)    # the median's se at n = 4000 is ~2 %
