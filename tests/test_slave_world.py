"""Slave world: tracking, contact force vs J^T tau, impact shape, z/roll axes, scenes."""
import json

import numpy as np
import pytest

from slave.scenes import get_scene, scene_names
from slave.world import World, WorldParams, _min_jerk

WALL_X = 0.335


def reach(w, x0, x1, T, y=0.0, z=0.05, steps=1500, y1=None, t_slide=None):
    """Min-jerk reach x0 -> x1 in T; optional slide y -> y1 starting at t_slide (also T long)."""
    out = []
    for k in range(steps):
        t = (k + 1) * w.dt
        yy = y if y1 is None else y + (y1 - y) * _min_jerk(t - t_slide, T)
        out.append(w.step((x0 + (x1 - x0) * _min_jerk(t, T), yy, z, 0.0)))
    return out


def force_from_torques(w, s):
    J = w.arm.jacobian(s.q)[:2, :2]
    return -np.linalg.solve(J.T, s.tau[:2])       # force ON the tip implied by tau = J^T F_push


def test_free_space_tracking_of_a_5cm_min_jerk_reach():
    w = World("free")
    xs = [0.28 + 0.05 * _min_jerk((k + 1) * w.dt, 0.5) for k in range(1000)]
    st = [w.step((x, 0.0, 0.05, 0.0)) for x in xs]
    err = np.array([s.tip[0] - x for s, x in zip(st, xs)])
    assert np.abs(err).max() < 3e-3              # during the reach
    assert abs(err[-1]) < 1e-4                   # settled
    assert all(not s.in_contact and np.all(s.force == 0.0) for s in st)
    assert abs(st[-1].tip[1]) < 1e-4 and st[-1].tip[2] == pytest.approx(0.05, abs=1e-5)


@pytest.mark.parametrize("y", [0.0, 0.06, -0.09])
def test_steady_push_force_equals_force_implied_by_joint_torques(y):
    w = World("lee2010")
    s = reach(w, 0.28, 0.350, 0.5, y=y)[-1]
    assert s.in_contact and [c[0] for c in s.contacts] == ["wall"]
    f_tau = force_from_torques(w, s)
    rel = np.linalg.norm(s.force[:2] - f_tau) / np.linalg.norm(f_tau)
    assert rel < 0.03
    # a command 1.5 cm beyond the wall presses a few newtons, below the device's 7.9 N peak
    assert 2.0 < -s.force[0] < 5.0
    assert s.tip[0] < WALL_X                      # the tip stays outside the wall
    assert s.force[2] == 0.0


def test_sliding_along_the_wall_gives_coulomb_friction_and_jt_balance():
    w = World("lee2010")
    st = reach(w, 0.28, 0.350, 0.5, y=0.0, y1=0.05, t_slide=0.9, steps=2000)
    # mid-slide (slow part excluded): kinetic friction mu = 0.3 (wall) x 1.0 (tip)
    mid = [s for s in st if 1.25 < s.t < 1.3]
    ratio = np.mean([-s.force[1] / -s.force[0] for s in mid])
    assert ratio == pytest.approx(0.3, rel=0.05)
    s = st[-1]
    f_tau = force_from_torques(w, s)
    assert np.linalg.norm(s.force[:2] - f_tau) / np.linalg.norm(f_tau) < 0.03


def test_impact_is_not_a_one_sample_spike():
    w = World("lee2010")
    st = reach(w, 0.28, 0.350, 0.5, steps=2000)        # the default task's reach
    fx = -np.array([s.force[0] for s in st])
    steady = fx[-300:].mean()
    assert 2.0 < steady < 5.0
    assert fx.max() / steady < 2.5                     # measured ~1.6
    assert np.abs(np.diff(fx)).max() < steady          # no single-step jump of the order of the steady force
    on = np.argmax(fx > 0.05)
    assert np.argmax(fx) - on >= 5                     # the peak builds over several ms


def test_table_contact_in_z_and_stroke():
    w = World("free")
    for _ in range(1500):
        s = w.step((0.30, 0.0, -0.01, 0.0))           # 1 cm below the table
    assert s.in_contact and s.force[2] > 0
    # the table carries what the z actuator pushes: F_table = -F_z
    assert s.force[2] == pytest.approx(-s.tau[2], rel=0.03)
    assert 2.0 < s.force[2] < 6.0
    assert -1e-3 < s.q[2] < 0.0                       # compliant table: < 1 mm penetration
    for _ in range(1500):
        s = w.step((0.30, 0.0, 0.5, 0.0))             # above the stroke
    assert s.q[2] <= 0.2 + 1e-12 and s.target_clamped and s.force[2] == 0.0


def test_wrist_roll_tracks():
    w = World("free")
    for _ in range(800):
        s = w.step((0.30, 0.02, 0.05, 0.7))
    assert s.tip[3] == pytest.approx(0.7, abs=1e-3)
    assert s.tip[3] == pytest.approx(s.q[0] + s.q[1] + s.q[3])


def test_unreachable_target_is_clamped_and_finite():
    w = World("free")
    for target in [(0.7, 0.0, 0.05, 0.0), (0.0, -0.44, 0.05, 0.0), (0.0, 0.0, 0.05, 0.0)]:
        for _ in range(300):
            s = w.step(target)
            assert np.all(np.isfinite(s.q)) and np.all(np.isfinite(s.force))
        assert s.target_clamped
        assert w.arm.within_limits(s.q, tol=1e-2)
    with pytest.raises(ValueError, match="finite"):
        w.step((np.inf, 0.0, 0.05, 0.0))
    with pytest.raises(ValueError):
        w.step((0.3, 0.0))


def test_random_targets_stay_stable():
    rng = np.random.default_rng(7)
    w = World("lee2010")
    x = np.array([0.28, 0.0, 0.05, 0.0])
    for _ in range(3000):
        x = x + rng.normal(0, [0.002, 0.002, 0.0005, 0.005])
        x[:2] = np.clip(x[:2], [0.15, -0.25], [0.40, 0.25])
        s = w.step(x)
        assert np.all(np.isfinite(s.q)) and np.abs(s.force).max() < 30.0


def test_deterministic_and_reset():
    a, b = World("lee2010", seed=3), World("lee2010", seed=3)
    sa = reach(a, 0.28, 0.35, 0.5, steps=700)
    sb = reach(b, 0.28, 0.35, 0.5, steps=700)
    np.testing.assert_array_equal(np.array([s.force for s in sa]), np.array([s.force for s in sb]))
    a.reset()
    assert a.t == 0.0
    sc = reach(a, 0.28, 0.35, 0.5, steps=700)
    np.testing.assert_array_equal(sc[-1].q, sa[-1].q)
    assert sa[-1].t == pytest.approx(0.7)


def test_box_is_pushed_and_compliant_plate_presses_back():
    w = World("lee2010")
    box0 = w.object_poses()["box"]
    # approach the box (centre 0.18, 0.24, 4 cm wide) from below in y, push it 3 cm
    for k in range(1000):
        w.step((0.18, 0.17, 0.05, 0.0))
    for k in range(1500):
        s = w.step((0.18, 0.17 + 0.06 * _min_jerk((k + 1) * w.dt, 1.0), 0.05, 0.0))
    box1 = w.object_poses()["box"]
    assert box1[1] - box0[1] > 0.01
    # compliant plate: face y = -0.20, 500 N/m; press 2 cm deep
    w = World("lee2010")
    for k in range(1000):
        w.step((0.24, -0.15, 0.05, 0.0))
    for k in range(2000):
        s = w.step((0.24, -0.15 - 0.07 * _min_jerk((k + 1) * w.dt, 0.8), 0.05, 0.0))
    assert [c[0] for c in s.contacts] == ["compliant"]
    plate_y = w.object_poses()["compliant"][1]
    deflection = (-0.205) - plate_y
    assert deflection > 0.002
    assert s.force[1] == pytest.approx(500.0 * deflection, rel=0.05)
    f_tau = force_from_torques(w, s)
    assert np.linalg.norm(s.force[:2] - f_tau) / np.linalg.norm(f_tau) < 0.03


def test_tip_above_objects_passes_over_them():
    w = World("lee2010")
    for _ in range(800):
        w.step((0.28, 0.0, 0.15, 0.0))                 # above the 0.10 m objects
    for k in range(1000):
        s = w.step((0.28 + 0.07 * _min_jerk((k + 1) * w.dt, 0.5), 0.0, 0.15, 0.0))
    assert not s.in_contact and s.tip[0] > 0.345


def test_scene_description_is_json_and_scenes_are_named():
    w = World("lee2010")
    d = w.scene_description()
    json.dumps(d)
    names = {o["name"]: o for o in d["objects"]}
    assert set(names) == {"wall", "box", "compliant"}
    wall = names["wall"]
    assert wall["center"][0] - wall["size"][0] / 2 == pytest.approx(WALL_X)
    assert wall["size"][1] == pytest.approx(0.24)
    assert d["table"]["z"] == 0.0
    assert World("free").scene_description()["objects"] == []
    assert set(scene_names()) >= {"lee2010", "free"}
    with pytest.raises(ValueError, match="free.*lee2010"):
        get_scene("nope")
    with pytest.raises(ValueError):
        World(dt=0.0)


def test_state_fields_and_points():
    w = World("lee2010")
    s = w.step((0.28, 0.0, 0.05, 0.0))
    for name, n in [("q", 4), ("qd", 4), ("tip", 4), ("force", 3), ("q_cmd", 4), ("target", 4),
                    ("tau", 4), ("probe", 2)]:
        assert getattr(s, name).shape == (n,)
    assert s.t == pytest.approx(1e-3)
    np.testing.assert_allclose(w.arm.fk(s.q), s.tip, atol=1e-12)
    assert w.points().shape == (9,)
    np.testing.assert_allclose(w.arm.fk(s.q_cmd), (0.28, 0.0, 0.05, 0.0), atol=1e-9)


def test_low_pass_option_smooths_and_keeps_steady_force():
    raw = World("lee2010")
    filt = World("lee2010", params=WorldParams(force_tau=0.003))
    fr = np.array([s.force[0] for s in reach(raw, 0.28, 0.35, 0.5)])
    ff = np.array([s.force[0] for s in reach(filt, 0.28, 0.35, 0.5)])
    assert np.abs(np.diff(ff)).max() < np.abs(np.diff(fr)).max()
    assert ff[-1] == pytest.approx(fr[-1], rel=1e-3)
