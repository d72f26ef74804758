"""The command blender spreads each new-sample jump over `blend` seconds and leaves smooth estimates alone."""
import numpy as np
import pytest

from slave.command import CommandBlender


def test_jump_is_spread_linearly_and_then_passes_through():
    b = CommandBlender(0.02)
    dt = 1e-3
    out = [b(0.0, np.array([0.0]), 1)]
    for k in range(1, 41):                       # estimate jumps from 0 to 1 mm at k = 1 (new sample)
        out.append(b(k * dt, np.array([1e-3]), 2))
    out = np.array(out)[:, 0]
    assert out[1] == pytest.approx(0.0, abs=1e-12)          # the jump is not applied at once
    assert np.all(np.diff(out[1:22]) == pytest.approx(1e-3 / 20))   # ramps over 20 ms
    assert np.all(out[21:] == 1e-3)                         # then the estimate itself


def test_smooth_estimate_without_new_samples_is_unchanged():
    b = CommandBlender(0.05)
    t = np.arange(0, 0.1, 1e-3)
    est = 0.3 + 0.1 * t
    got = [b(ti, np.array([e]), 7)[0] for ti, e in zip(t, est)]
    assert np.allclose(got, est)


def test_resume_from_hold_blends_from_the_held_command():
    b = CommandBlender(0.02)
    b.hold(np.array([0.30]))
    first = b(1.0, np.array([0.31]), 5)
    assert first[0] == pytest.approx(0.30)
    assert b(1.02, np.array([0.31]), 5)[0] == pytest.approx(0.31)


@pytest.mark.parametrize("bad", [-0.01, float("nan"), float("inf")])
def test_bad_blend_is_rejected(bad):
    with pytest.raises(ValueError, match="blend"):
        CommandBlender(bad)


def test_zero_blend_passes_through():
    b = CommandBlender(0.0)
    assert b(0.0, np.array([1.0]), 1)[0] == 1.0
    assert b(0.001, np.array([2.0]), 2)[0] == 2.0


def _slave_and_replica(delay, blend=0.02, predictor="kf", calibrate=False):
    from slave.command import CommandReplica
    from slave.core import SlaveConfig, SlaveCore
    slave = SlaveCore(SlaveConfig(predictor=predictor, predictors=(predictor,), command_blend=blend,
                                  calibrate=calibrate))
    return slave, CommandReplica(blend, delay=delay, slave_predictor=predictor)


@pytest.mark.parametrize("calibrate", [False, True])
@pytest.mark.parametrize("predictor", ["kf", "ekf", "hold"])
def test_replica_rebuilds_the_slave_command_exactly_when_the_delay_is_known(predictor, calibrate):
    """Same samples, same model, same blender: with the true forward delay the master's replica
    gives the slave's arm command itself (to rounding), tick by tick, through reaches. A
    self-calibrating slave announces each model it adopts; the replica, following it once the
    announcement has come back, gives its command again, exactly."""
    from master.operator import min_jerk
    from predict.selfcal import REPLAY_DYNAMICS, dynamics_from_vector
    delay, back = 0.0635, 0.0715   # between ticks: no rounding ties on who sees a sample first
    slave, replica = _slave_and_replica(delay, predictor=predictor, calibrate=calibrate)
    rng = np.random.default_rng(3)
    home = np.array(slave.world.state.tip, dtype=float)
    goal = home + np.array([0.04, 0.03, 0.0, 0.2])
    pending, announced = [], []
    worst, n, first_in, adopted_until, adoptions = 0.0, 0, float("inf"), -1.0, 0
    catching_up = 0
    for k in range(4000):
        now = k * 1e-3
        if k % 20 == 0:
            s = float(min_jerk(1.0 - abs(1.0 - (now % 2.0)))[0])        # out and back every 2 s
            sample = home + (goal - home) * s + rng.normal(0, 3e-4, 4)
            pending.append((now, sample))
            replica.sent(now, sample)
        while pending and pending[0][0] + delay <= now:
            t_s, v = pending.pop(0)
            applied = getattr(slave.bank.predictors[predictor], "refits_applied", 0)
            slave.on_motion(t_s, now, v)
            if getattr(slave.bank.predictors[predictor], "refits_applied", 0) != applied:
                adoptions += 1             # until the replica has it (and the blends of the change are over)
                adopted_until = now + back + 0.25 + 0.1
            first_in = min(first_in, now)
        slave.tick(now)
        model = slave.model_announcement(now)
        if model is not None:
            announced.append((now + back, model))
        while announced and announced[0][0] <= now:
            replica.follow(*dynamics_from_vector(announced.pop(0)[1]))
        cmd = replica.command(now)
        if replica.following:          # catching up, two samples a tick at least: fewer ticks than samples
            catching_up += 1
            assert catching_up <= REPLAY_DYNAMICS
            continue
        catching_up = 0
        if slave.bank.last_sample_time is None:      # the slave holds its tip; the replica has nothing
            assert cmd is None
            continue
        if now < first_in + 0.12 or now < adopted_until:   # the slave's first blends start from its tip,
            continue                                        # which only it knows (decays 20x a sample)
        worst = max(worst, float(np.max(np.abs(cmd - slave.blender._last_out))))
        n += 1
    assert (adoptions > 0) == (calibrate and predictor != "hold"), adoptions
    assert replica.followed == adoptions and n > 2500
    assert worst < 1e-9


def test_replica_ignores_repeated_and_older_announcements():
    from predict.selfcal import dynamics_from_vector, dynamics_vector
    from slave.command import CommandReplica
    replica = CommandReplica(slave_predictor="kf")
    new = {"q": 0.5, "tau_v": 0.2, "sigma": 1e-3}
    assert replica.follow(*dynamics_from_vector(dynamics_vector(2, new)))
    assert not replica.follow(*dynamics_from_vector(dynamics_vector(2, new)))
    assert not replica.follow(*dynamics_from_vector(dynamics_vector(1, {**new, "q": 9.0})))
    assert replica.diagnostics() == {"followed": 2, "fitted": new}


def test_replica_with_a_wrong_delay_is_off_by_about_the_motion_over_the_error():
    """A 20 ms delay error shifts which samples count as arrived: the command differs by roughly the
    distance covered in 20 ms, not by more (the replica degrades gracefully)."""
    from master.operator import min_jerk
    slave, replica = _slave_and_replica(0.0835)
    home = np.array(slave.world.state.tip, dtype=float)
    goal = home + np.array([0.05, 0.0, 0.0, 0.0])
    pending, errs = [], []
    for k in range(1500):
        now = k * 1e-3
        if k % 20 == 0:
            sample = home + (goal - home) * float(min_jerk(min(1.0, now))[0])
            pending.append((now, sample))
            replica.sent(now, sample)
        while pending and pending[0][0] + 0.0635 <= now:
            t_s, v = pending.pop(0)
            slave.on_motion(t_s, now, v)
        slave.tick(now)
        cmd = replica.command(now)
        if cmd is not None and now > 0.2:
            errs.append(abs(cmd[0] - slave.blender._last_out[0]))
    peak_speed = 0.05 * 1.875          # min-jerk peak speed over a 1 s, 5 cm reach (m/s)
    assert max(errs) > 1e-4            # the wrong delay is visible ...
    assert max(errs) < 2 * peak_speed * 0.02 + 1e-3    # ... but bounded by ~ the motion in the error


def test_replica_rejects_an_unknown_slave_predictor():
    from slave.command import CommandReplica
    with pytest.raises(ValueError, match="slave predictor"):
        CommandReplica(slave_predictor="magic")
