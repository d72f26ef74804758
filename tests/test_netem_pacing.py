"""netem.link.pacing: the loop statistics every live summary carries."""
import numpy as np

from netem.link.pacing import LoopStats


def test_loop_stats_summarise_lateness_and_work_as_numpy_percentiles():
    rng = np.random.default_rng(1)
    late, work = rng.exponential(20.0, 3000), rng.gamma(4.0, 100.0, 2999)
    stats = LoopStats(1000.0)
    for x in late:
        stats.add(x)
    for x in work:
        stats.add_work(x)
    s = stats.summary()
    assert s["ticks"] == 3000 and s["overruns"] == 0
    for key, v in (("period_error_us", late), ("work_us", work)):
        v32 = v.astype(np.float32)          # kept as float32
        assert s[key] == {"p50": float(np.percentile(v32, 50)), "p99": float(np.percentile(v32, 99)),
                          "max": float(v32.max())}, key


def test_loop_stats_keep_the_newest_in_their_ring_and_say_none_before_any_tick():
    assert LoopStats(1000.0).summary()["work_us"] == {"p50": None, "p99": None, "max": None}
    stats = LoopStats(1000.0, keep=10)
    for x in range(25):
        stats.add_work(float(x))
    assert stats.summary()["work_us"]["max"] == 24.0 and stats.summary()["work_us"]["p50"] == 19.5
