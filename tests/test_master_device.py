"""Haptic device: workspace clamp, quantisation, force limits (peak, thermal), map."""

import math

import numpy as np
import pytest

from master.device import (CONTINUOUS_FORCE, PEAK_FORCE, RESOLUTION, THERMAL_TAU, DeviceMap,
                           HapticDevice)
from master.scenario import load_scenario


def test_clamp_to_workspace_and_count():
    dev = HapticDevice()
    np.testing.assert_array_equal(dev.clamp([0.01, -0.02, 0.03, 0.5]), [0.01, -0.02, 0.03, 0.5])
    assert dev.counters["clamped"] == 0
    np.testing.assert_allclose(dev.clamp([0.07, -0.2, 0.0501, 4.0]), [0.05, -0.05, 0.05, math.pi])
    assert dev.counters["clamped"] == 1
    # non-finite position -> last good one, counted
    np.testing.assert_allclose(dev.clamp([np.nan, 0, 0, 0]), [0.05, -0.05, 0.05, math.pi])
    assert dev.counters["nonfinite_position"] == 1


def test_quantisation_to_encoder_resolution():
    dev = HapticDevice()
    assert RESOLUTION == pytest.approx(0.0231e-3, rel=1e-3)
    x = np.random.default_rng(0).uniform(-0.05, 0.05, (1000, 4))
    q = np.array([dev.read(p) for p in x])
    err = q[:, :3] - x[:, :3]
    assert np.abs(err).max() <= RESOLUTION / 2 + 1e-15
    steps = q[:, :3] / RESOLUTION
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    # quantisation error is uniform: std = res / sqrt(12)
    assert np.std(err) == pytest.approx(RESOLUTION / math.sqrt(12), rel=0.1)
    # a step smaller than half a count does not move the reading
    a = dev.read([0.0, 0.0, 0.0, 0.0])
    b = dev.read([0.4 * RESOLUTION, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(a, b)


def test_peak_force_limit_keeps_direction():
    dev = HapticDevice()
    f = dev.render([30.0, -40.0, 0.0], 1e-3)
    assert np.linalg.norm(f) == pytest.approx(PEAK_FORCE)
    np.testing.assert_allclose(f / np.linalg.norm(f), [0.6, -0.8, 0.0])
    assert dev.counters["peak_limited"] == 1
    # below the peak and a cold device: rendered unchanged
    np.testing.assert_array_equal(dev.render([1.0, 2.0, -3.0], 1e-3), [1.0, 2.0, -3.0])


def test_nonfinite_force_is_zero_and_counted():
    dev = HapticDevice()
    for bad in ([np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf]):
        np.testing.assert_array_equal(dev.render(bad, 1e-3), [0, 0, 0])
    assert dev.counters["nonfinite_force"] == 3
    with pytest.raises(ValueError, match="3 components"):
        dev.render([1.0, 2.0], 1e-3)
    with pytest.raises(ValueError, match="dt"):
        dev.render([1.0, 2.0, 3.0], 0.0)


def test_thermal_limit_continuous_force():
    dev = HapticDevice()
    dt = 1e-3
    demand = np.array([5.0, 0.0, 0.0])
    out = np.array([dev.render(demand, dt)[0] for _ in range(60_000)])   # 60 s at 1 kHz
    # a cold device gives the full 5 N for tau * ln(1 / (1 - (Fc/F)^2)) ~ 1.31 s
    t_full = THERMAL_TAU * math.log(1 / (1 - (CONTINUOUS_FORCE / 5.0) ** 2))
    n_full = int(np.sum(out >= 5.0 - 1e-12))
    assert abs(n_full * dt - t_full) < 0.01
    # then it settles to the continuous rating, never below it
    assert out[-1] == pytest.approx(CONTINUOUS_FORCE, rel=2e-3)
    assert out.min() >= CONTINUOUS_FORCE - 1e-9
    # the heat state (EWMA of |F|^2) never exceeds Fc^2
    assert dev.thermal_rms <= CONTINUOUS_FORCE * (1 + 1e-9)
    assert dev.counters["thermal_limited"] > 50_000
    # cooling down restores the peak capability
    for _ in range(60_000):
        dev.render([0.0, 0.0, 0.0], dt)
    assert np.linalg.norm(dev.render([7.9, 0, 0], dt)) == pytest.approx(7.9)


def test_peak_duration_from_cold():
    dev = HapticDevice()
    out = np.array([np.linalg.norm(dev.render([0, 0, 9.0], 1e-3)) for _ in range(2000)])
    n_peak = int(np.sum(out >= PEAK_FORCE - 1e-9))
    expect = THERMAL_TAU * math.log(1 / (1 - (CONTINUOUS_FORCE / PEAK_FORCE) ** 2))   # ~0.50 s
    assert abs(n_peak * 1e-3 - expect) < 0.01
    assert out.max() <= PEAK_FORCE + 1e-12


def test_force_below_continuous_is_never_limited():
    dev = HapticDevice()
    for _ in range(20_000):
        f = dev.render([1.0, 1.0, 0.9], 1e-3)     # |F| = 1.61 N < 1.75 N
    np.testing.assert_array_equal(f, [1.0, 1.0, 0.9])
    assert dev.counters["thermal_limited"] == 0 and dev.counters["peak_limited"] == 0


def test_device_map_defaults_and_round_trip():
    m = DeviceMap()
    np.testing.assert_allclose(m.to_slave([0, 0, 0, 0]), [0.30, 0.00, 0.05, 0.0])
    np.testing.assert_allclose(m.to_slave([0.05, 0, 0, 0])[0], 0.350)
    np.testing.assert_allclose(m.to_slave([-0.02, 0, 0, 0])[0], 0.28)
    x = np.random.default_rng(1).uniform(-0.05, 0.05, (100, 4))
    for mm in (m, DeviceMap(1.7, (0.25, -0.05, 0.1, 0.3))):
        np.testing.assert_allclose(mm.to_device(mm.to_slave(x)), x, atol=1e-15)
        np.testing.assert_allclose(mm.to_slave(mm.to_device(x)), x, atol=1e-15)
    m2 = DeviceMap(2.0, (0.3, 0, 0.05, 0.1))
    np.testing.assert_allclose(m2.to_slave([0.01, 0.02, 0.0, 0.2]), [0.32, 0.04, 0.05, 0.3])
    # forces: power-preserving by default (force_scale = scale), overridable
    np.testing.assert_allclose(m2.to_device_force([-3.0, 0.0, 1.0]), [-6.0, 0.0, 2.0])
    np.testing.assert_allclose(DeviceMap(2.0, force_scale=0.5).to_device_force([4.0, 0, 0]), [2.0, 0, 0])
    v = np.array([0.1, -0.2, 0.05])
    f = np.array([-3.0, 0.5, 1.0])
    assert np.dot(f, m2.scale * v) == pytest.approx(np.dot(m2.to_device_force(f), v))
    with pytest.raises(ValueError, match="scale"):
        DeviceMap(0.0)


def test_device_map_from_scenario():
    sc = load_scenario("lee2010")
    m = DeviceMap.from_scenario(sc)
    assert m.scale == 1.0
    np.testing.assert_allclose(m.offset, [0.30, 0.00, 0.05, 0.0])
    np.testing.assert_allclose(m.to_slave(sc.waypoints[0].pos)[0], 0.350)
