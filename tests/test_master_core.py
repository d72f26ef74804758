"""master.core pieces that need no processes: the forward-delay estimate and config checks."""
import numpy as np
import pytest

from master.core import ForwardDelay, MasterConfig, MasterCore
from master.scenario import load_scenario


def test_forward_delay_follows_the_return_delay_when_the_paths_agree():
    fd = ForwardDelay()
    assert fd.value is None
    rng = np.random.default_rng(0)
    for k in range(3000):
        d = 0.063 + 0.01 * np.sin(k / 300) + rng.normal(0, 1e-3)
        fd.on_return(d)
        fd.on_echo(d)
    assert fd.value == pytest.approx(0.063 + 0.01 * np.sin(2999 / 300), abs=3e-3)


def test_forward_delay_carries_the_asymmetry_the_echo_shows():
    """20 ms forward, 100 ms back: the estimate converges to the forward delay (within the
    dead band), not the return one; a 3 ms difference stays inside the dead band."""
    fd = ForwardDelay()
    for _ in range(5000):                # 5 s of force samples
        fd.on_return(0.100)
        fd.on_echo(0.020)
    assert fd.value == pytest.approx(0.020 + fd.deadband, abs=1e-3)
    fd.reset()
    for _ in range(5000):
        fd.on_return(0.063)
        fd.on_echo(0.060)
    assert fd.value == pytest.approx(0.063, abs=1e-9)
    fd.reset()
    assert fd.value is None


def test_echo_alone_gives_an_estimate_and_bad_echoes_are_ignored():
    sc = load_scenario("lee2010")
    core = MasterCore(sc, MasterConfig())
    for bad in (float("nan"), -1.0, 1e9):
        core.on_forward_delay(bad)
    assert core.forward_delay.value is None
    core.on_forward_delay(0.05)
    assert core.replica.delay == pytest.approx(0.05)


def test_the_slaves_model_announcements_reach_the_replica_and_implausible_ones_are_counted():
    """A valid announcement (predict.selfcal.dynamics_vector) is followed, Gamma law and all; one no fit
    could have made (wrong length, non-finite, q <= 0, version 0, unknown law, bad law) is ignored and
    counted, and the replica keeps the model it had."""
    from predict.models import GammaNoise
    from predict.selfcal import dynamics_vector
    core = MasterCore(load_scenario("lee2010"), MasterConfig())
    law = GammaNoise(2.0, 3e-4, outliers=0.01)
    core.on_slave_model(dynamics_vector(1, {"q": 0.2, "tau_v": None, "sigma": 5e-4, "obs_noise": law}))
    assert core.replica.diagnostics() == {"followed": 1, "fitted": {"q": 0.2, "tau_v": None, "sigma": 5e-4,
                                                                    "obs_noise": law}}
    good = dynamics_vector(2, {"q": 0.3, "tau_v": 0.1, "sigma": 4e-4})
    bad = [good[:-1], np.r_[good, 0.0], np.where(np.arange(good.size) == 1, np.nan, good),
           np.where(np.arange(good.size) == 1, -0.3, good), np.where(np.arange(good.size) == 0, 0.0, good),
           np.where(np.arange(good.size) == 4, 3.0, good), np.where(np.arange(good.size) == 4, 2.0, good)]
    for v in bad:
        core.on_slave_model(v)
    assert core.rejected_announcements == len(bad)
    assert core.replica.followed == 1


def test_unknown_contact_input_is_refused():
    with pytest.raises(ValueError, match="contact_input"):
        MasterCore(load_scenario("lee2010"), MasterConfig(contact_input="telepathy"))


def test_a_force_sample_before_the_first_tick_waits_for_its_u():
    """Live, the slave streams before the master's first tick: such a sample reaches the contact PF at
    that tick, with the tick's u, never with a made-up u = 0 (which put the PF's wall prior 28 cm
    from the arm and cost the first press 4x its offline error)."""
    sc = load_scenario("lee2010")
    core = MasterCore(sc, MasterConfig.from_scenario(sc, predictor="pf_contact", particles=50))
    seen = []
    observe = core.bank.observe
    core.bank.observe = lambda t, v, u=None, arrival=None: seen.append((t, u)) or observe(t, v, u=u, arrival=arrival)
    core.start(0.0)
    core.on_force(-0.01, 0.0, [0.0, 0.0, 0.0], truth=[0.0, 0.0, 0.0])
    assert seen == [] and core.bank.last_sample_time is None
    core.tick(0.0)
    assert [t for t, _ in seen] == [-0.01] and core.bank.last_sample_time == -0.01
    assert np.allclose(seen[0][1], core.contact_u) and abs(core.contact_u[0]) > 0.1   # the arm's x, not 0
    core.on_force(0.0, 0.001, [0.0, 0.0, 0.0], truth=[0.0, 0.0, 0.0])
    assert [t for t, _ in seen] == [-0.01, 0.0]                  # from then on, at once


def test_a_burst_of_force_samples_is_taken_in_a_few_per_tick_in_order_and_none_is_lost():
    """The proxy's jitter releases several force samples in one tick, each ~0.1-0.25 ms through the
    bank: past TAKE_IN_PER_TICK a tick leaves the rest, in arrival order, to the next ticks, and samples
    arriving meanwhile queue behind them (in order: the filters would drop an older one). Counted."""
    from master.core import TAKE_IN_PER_TICK as K
    sc = load_scenario("lee2010")
    core = MasterCore(sc, MasterConfig.from_scenario(sc, predictor="pf_contact", particles=50))
    seen = []
    observe = core.bank.observe
    core.bank.observe = lambda t, v, u=None, arrival=None: seen.append(t) or observe(t, v, u=u, arrival=arrival)
    core.start(0.0)
    core.tick(0.0)
    burst = [0.001 * i for i in range(1, 4 * K + 2)]          # 4K + 1 samples before one tick
    for t in burst:
        assert core.on_force(t - 0.06, t, [0.1, 0.0, 0.0], truth=[0.1, 0.0, 0.0])
    assert seen == [t - 0.06 for t in burst[:K]]
    core.tick(0.001)
    assert len(seen) == K                                      # K per loop iteration, the tick's drain included
    per_tick, now, t_new = [], 0.002, burst[-1]
    while core._deferred:
        before = len(seen)
        t_new += 0.001                                         # one more arrives before each tick
        core.on_force(t_new - 0.06, now, [0.1, 0.0, 0.0], truth=[0.1, 0.0, 0.0])
        core.tick(now)
        per_tick.append(len(seen) - before)
        now += 0.001
        assert len(per_tick) < len(burst)                      # each tick gains K - 1 on the arrivals
    assert per_tick[-1] <= K and set(per_tick[:-1]) == {K}
    expected = [t - 0.06 for t in burst] + [round(burst[-1] + 0.001 * i, 9) - 0.06 for i in range(1, len(per_tick) + 1)]
    assert np.allclose(seen, expected) and seen == sorted(seen)
    core.on_force(t_new + 0.001 - 0.06, now, [0.1, 0.0, 0.0], truth=[0.1, 0.0, 0.0])
    assert len(seen) == len(expected) + 1                      # the backlog gone: at once again
    assert core.summary()["safety"]["deferred_samples"] == core.deferred == len(burst) - K + len(per_tick)
