"""SCARA kinematics: FK/IK round trips on both elbows, limits and clamping, Jacobian."""
import math

import numpy as np
import pytest

from slave.kinematics import Scara

ARM = Scara()
LO, HI = np.array(ARM.q_min), np.array(ARM.q_max)


def random_q(rng, n, branch):
    q = rng.uniform(LO, HI, size=(n, 4))
    q2 = rng.uniform(0.05, HI[1] - 1e-3, n)          # away from the stretched singularity
    q[:, 1] = q2 if branch == "right" else -q2
    # keep roll - q1 - q2 itself within the J4 limits (the exact-roll case)
    return q


@pytest.mark.parametrize("branch", ["right", "left"])
def test_fk_ik_round_trip_both_branches(branch):
    rng = np.random.default_rng(1)
    q = random_q(rng, 500, branch)
    pose = ARM.fk(q)
    back = ARM.ik(pose, elbow=branch)
    np.testing.assert_allclose(back, q, atol=1e-9)
    for p in pose[:50]:
        s = ARM.solve(p, elbow=branch)
        assert not s.clamped and s.elbow == branch
        np.testing.assert_allclose(s.pose, p, atol=1e-12)


def test_nearest_follows_q_ref_and_prefers_feasible_branch():
    rng = np.random.default_rng(2)
    for branch in ("right", "left"):
        q = random_q(rng, 200, branch)
        back = ARM.ik(ARM.fk(q), elbow="nearest", q_ref=q)
        np.testing.assert_allclose(back, q, atol=1e-9)
    # (0.335, -0.12) needs J1 < -62 deg on the right elbow: nearest must take the left one
    s = ARM.solve((0.335, -0.12, 0.05, 0.0), elbow="nearest")
    assert s.elbow == "left" and not s.clamped
    s_right = ARM.solve((0.335, -0.12, 0.05, 0.0), elbow="right")
    assert s_right.clamped and "j1" in s_right.reason
    # home of the lee2010 task: the left elbow has the larger limit margin
    assert ARM.solve((0.28, 0.0, 0.05, 0.0)).elbow == "left"


def test_fk_vectorised_matches_scalar_and_points():
    rng = np.random.default_rng(3)
    q = rng.uniform(LO, HI, size=(20, 4))
    pose = ARM.fk(q)
    for qi, pi in zip(q, pose):
        np.testing.assert_allclose(ARM.fk(qi), pi)
        np.testing.assert_allclose(ARM.fk_xy(qi[0], qi[1]), pi[:2])
    pts = ARM.points(q)
    assert pts.shape == (20, 9)
    np.testing.assert_allclose(pts[:, 0:2], 0.0)
    np.testing.assert_allclose(np.linalg.norm(pts[:, 3:5], axis=1), ARM.l1)
    np.testing.assert_allclose(np.linalg.norm(pts[:, 6:8] - pts[:, 3:5], axis=1), ARM.l2)
    np.testing.assert_allclose(pts[:, 6:9], pose[:, 0:3])
    np.testing.assert_allclose(pts[:, [2, 5, 8]], q[:, [2, 2, 2]])


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(4)
    q = rng.uniform(LO, HI, size=(50, 4))
    J = ARM.jacobian(q)
    assert J.shape == (50, 4, 4)
    h = 1e-6
    for i in range(4):
        e = np.zeros(4)
        e[i] = h
        fd = (ARM.fk(q + e) - ARM.fk(q - e)) / (2 * h)
        np.testing.assert_allclose(J[:, :, i], fd, atol=1e-7)
    np.testing.assert_allclose(ARM.jacobian(q[0]), J[0])


def brute_nearest(x, y, n=721):
    q1 = np.linspace(LO[0], HI[0], n)[:, None]
    q2 = np.linspace(LO[1], HI[1], n)[None, :]
    tx = ARM.l1 * np.cos(q1) + ARM.l2 * np.cos(q1 + q2)
    ty = ARM.l1 * np.sin(q1) + ARM.l2 * np.sin(q1 + q2)
    return np.hypot(tx - x, ty - y).min()


@pytest.mark.parametrize("xy", [(0.6, 0.1), (0.0, 0.0), (0.05, 0.02), (0.0, -0.44),
                                (-0.05, -0.44), (0.03, -0.3), (-0.2, -0.5), (0.1, -0.42)])
def test_ik_reaches_or_clamps_to_nearest_reachable_within_limits(xy):
    s = ARM.solve((xy[0], xy[1], 0.05, 0.0))
    assert np.all(np.isfinite(s.q)) and ARM.within_limits(s.q)
    d = math.hypot(s.pose[0] - xy[0], s.pose[1] - xy[1])
    best = brute_nearest(*xy)
    assert d <= best + 2e-3
    assert s.clamped == (best > 2e-3)
    if s.clamped:
        assert s.reason


def test_random_planar_targets_never_nan():
    rng = np.random.default_rng(5)
    for x, y in rng.uniform(-0.6, 0.6, size=(300, 2)):
        for elbow in ("right", "left", "nearest"):
            s = ARM.solve((x, y, 0.05, 0.0), elbow=elbow)
            assert np.all(np.isfinite(s.q)) and ARM.within_limits(s.q)
            if elbow == "right":
                assert s.q[1] >= 0
            if elbow == "left":
                assert s.q[1] <= 0


def test_z_and_roll_limits():
    s = ARM.solve((0.3, 0.0, 0.5, 0.0))
    assert s.clamped and "z" in s.reason and s.q[2] == pytest.approx(0.2)
    s = ARM.solve((0.3, 0.0, -0.1, 0.0))
    assert s.clamped and s.q[2] == 0.0
    # roll far outside +-360 deg: same tool orientation, q4 within limits, not a clamp
    for roll in (-20.0, -7.0, 3.0, 9.0, 30.0):
        s = ARM.solve((0.3, 0.05, 0.05, roll), q_ref=(1.0, -1.6, 0.05, 0.0))
        assert ARM.within_limits(s.q) and not s.clamped
        assert math.remainder(s.pose[3] - roll, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_bad_input_raises_clear_errors():
    with pytest.raises(ValueError, match="finite"):
        ARM.ik((np.nan, 0.0, 0.05, 0.0))
    with pytest.raises(ValueError, match="elbow"):
        ARM.ik((0.3, 0.0, 0.05, 0.0), elbow="up")
    with pytest.raises(ValueError):
        ARM.ik((0.3, 0.0, 0.05))
    with pytest.raises(ValueError):
        ARM.fk([0.0, 0.0])
    with pytest.raises(ValueError):
        Scara(l1=-1.0)


def test_reach_figures():
    assert ARM.r_max == pytest.approx(0.45)
    assert ARM.r_min == pytest.approx(0.1356, abs=1e-4)   # J2 +-147.25 deg
    assert ARM.within_limits(np.zeros(4))
    assert not ARM.within_limits([math.radians(250), 0, 0.05, 0])
