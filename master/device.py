"""Haptic device model (PHANTOM Desktop class) and the device -> slave map.

:class:`HapticDevice`
    - workspace: a 0.1 m cube centred on 0 (x, y, z in [-0.05, 0.05] m), roll in
      [-pi, pi]; positions outside are clamped (counted).
    - position sensing: encoder quantisation, 0.023 mm in x, y, z (the PHANTOM
      Desktop's nominal "> 1100 dpi" = 25.4 mm / 1100 = 0.0231 mm) and 2 pi / 4096
      rad in roll (assumed: a 12-bit gimbal encoder; the vendor gives no figure).
    - force rendering, once per servo tick (1 kHz): non-finite commands -> zero
      (counted); the magnitude is limited to the 7.9 N peak (direction kept); a
      thermal model limits the sustained force to the 1.75 N continuous rating:
      the motor heat is tracked as an exponentially weighted mean of |F|^2,
      ``H <- (1 - a) H + a |F|^2``, ``a = 1 - exp(-dt / tau)``, tau = 10 s (assumed,
      small DC motor winding), and each tick |F| is capped so that H never exceeds
      F_cont^2. A fresh device gives 7.9 N for ~0.5 s, 5 N for ~1.3 s, any force up
      to 1.75 N forever; under sustained demand the output settles at 1.75 N.

:class:`DeviceMap`
    ``slave_xyz = scale * device_xyz + offset_xyz``, ``slave_roll = device_roll +
    offset_roll``; forces ``device_force = force_scale * slave_force`` with
    ``force_scale = scale`` by default (power-preserving: F_s . v_s = F_d . v_d).
"""

from __future__ import annotations

import math

import numpy as np

from master.scenario import DEVICE_HALF_RANGE, Scenario

__all__ = ["HapticDevice", "DeviceMap", "PEAK_FORCE", "CONTINUOUS_FORCE", "RESOLUTION",
           "ROLL_RESOLUTION", "THERMAL_TAU", "SERVO_RATE"]

PEAK_FORCE = 7.9                  # N, PHANTOM Desktop max exertable force
CONTINUOUS_FORCE = 1.75           # N, continuous exertable force (24 h)
RESOLUTION = 25.4e-3 / 1100.0     # m, 0.0231 mm encoder resolution (> 1100 dpi)
ROLL_RESOLUTION = 2.0 * math.pi / 4096.0   # rad (assumed)
THERMAL_TAU = 10.0                # s, thermal time constant (assumed)
SERVO_RATE = 1000.0               # Hz, force rendering rate


class HapticDevice:
    """PHANTOM Desktop class device: clamp, quantise, render forces with limits.

    Counters (``counters`` dict): ``clamped`` (positions clamped), ``nonfinite_position``,
    ``nonfinite_force``, ``peak_limited``, ``thermal_limited``, ``rendered`` (ticks).
    """

    def __init__(self, half_range: float = DEVICE_HALF_RANGE, resolution: float = RESOLUTION,
                 roll_resolution: float = ROLL_RESOLUTION, peak_force: float = PEAK_FORCE,
                 continuous_force: float = CONTINUOUS_FORCE, thermal_tau: float = THERMAL_TAU,
                 rate_hz: float = SERVO_RATE):
        if not (half_range > 0 and resolution >= 0 and roll_resolution >= 0):
            raise ValueError("HapticDevice: half_range > 0 m, resolutions >= 0")
        if not (peak_force > 0 and 0 < continuous_force <= peak_force and thermal_tau > 0):
            raise ValueError("HapticDevice: need 0 < continuous_force <= peak_force and thermal_tau > 0 s")
        if not rate_hz > 0:
            raise ValueError("HapticDevice: rate_hz must be > 0")
        self.half_range = float(half_range)
        self.resolution = float(resolution)
        self.roll_resolution = float(roll_resolution)
        self.peak_force = float(peak_force)
        self.continuous_force = float(continuous_force)
        self.thermal_tau = float(thermal_tau)
        self.rate_hz = float(rate_hz)
        self.lo = np.array([-half_range] * 3 + [-math.pi])
        self.hi = np.array([half_range] * 3 + [math.pi])
        self._lo, self._hi = self.lo.tolist(), self.hi.tolist()
        self._res = np.array([self.resolution] * 3 + [self.roll_resolution])
        self._inv = 1.0 / np.where(self._res > 0, self._res, 1.0)
        self._all_res = bool((self._res > 0).all())
        self.reset()

    def reset(self) -> None:
        self.heat = 0.0                       # EWMA of |F|^2 (N^2)
        self.last_position = np.zeros(4)
        self.last_force = np.zeros(3)
        self.counters = {"clamped": 0, "nonfinite_position": 0, "nonfinite_force": 0,
                         "peak_limited": 0, "thermal_limited": 0, "rendered": 0}

    # ------------------------------------------------------------------ position
    def clamp(self, pos) -> np.ndarray:
        """Clamp a pose (x, y, z, roll) to the workspace. Non-finite -> last good pose."""
        p = np.array(pos, dtype=float).reshape(4)
        x = p.tolist()
        if not math.isfinite(x[0] + x[1] + x[2] + x[3]):
            self.counters["nonfinite_position"] += 1
            return self.last_position.copy()
        c = [min(max(v, lo), hi) for v, lo, hi in zip(x, self._lo, self._hi)]
        if c != x:
            self.counters["clamped"] += 1
            p = np.array(c)
        self.last_position = p
        return p.copy()

    def quantise(self, pos) -> np.ndarray:
        """Round to the encoder resolution (0.023 mm; roll 2 pi / 4096)."""
        p = np.array(pos, dtype=float).reshape(4)
        if self._all_res:
            return np.rint(p * self._inv) * self._res
        return np.where(self._res > 0, np.rint(p * self._inv) * self._res, p)

    def read(self, pos) -> np.ndarray:
        """What the device's encoders report for a hand pose: clamp, then quantise."""
        return self.quantise(self.clamp(pos))

    # ------------------------------------------------------------------ force
    @property
    def thermal_rms(self) -> float:
        """sqrt of the thermal state: the exponentially weighted RMS force (N)."""
        return math.sqrt(self.heat)

    def render(self, force, dt: float = 1.0 / SERVO_RATE) -> np.ndarray:
        """Render a commanded force (3,) N for one servo tick of ``dt`` s.

        Returns the force actually applied to the hand (device frame, N).
        """
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"HapticDevice.render: dt must be a finite number > 0 s, got {dt}")
        f = np.array(force, dtype=float).reshape(-1)
        if f.shape != (3,):
            raise ValueError(f"HapticDevice.render: force must have 3 components (N), got {f.shape}")
        self.counters["rendered"] += 1
        mag = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
        if not math.isfinite(mag):
            self.counters["nonfinite_force"] += 1
            f = np.zeros(3)
            mag = 0.0
        a = -math.expm1(-dt / self.thermal_tau)
        fc2 = self.continuous_force ** 2
        # largest |F| keeping the heat at or below fc^2 after this tick
        allowed2 = max(fc2, (fc2 - (1.0 - a) * self.heat) / a)
        limit = min(self.peak_force, math.sqrt(allowed2))
        if mag > limit:
            if mag > self.peak_force and limit == self.peak_force:
                self.counters["peak_limited"] += 1
            else:
                self.counters["thermal_limited"] += 1
            f = f * (limit / mag)
            mag = limit
        self.heat = (1.0 - a) * self.heat + a * mag * mag
        self.last_force = f
        return f


class DeviceMap:
    """Device space -> slave coordinates (4-DoF) and slave force -> device force."""

    def __init__(self, scale: float = 1.0, offset=(0.30, 0.00, 0.05, 0.0),
                 force_scale: float | None = None):
        if not (scale > 0 and math.isfinite(scale)):
            raise ValueError(f"DeviceMap: scale must be a finite number > 0, got {scale}")
        self.scale = float(scale)
        self.offset = np.array(offset, dtype=float).reshape(4)
        self.force_scale = self.scale if force_scale is None else float(force_scale)
        self._s = np.array([self.scale] * 3 + [1.0])

    @classmethod
    def from_scenario(cls, sc: Scenario) -> "DeviceMap":
        return cls(sc.map.scale, sc.map.offset, sc.map.force_scale)

    def to_slave(self, device_pos) -> np.ndarray:
        """(…, 4) device pose -> slave pose (x, y, z m, roll rad)."""
        return np.asarray(device_pos, dtype=float) * self._s + self.offset

    def to_device(self, slave_pos) -> np.ndarray:
        """(…, 4) slave pose -> device pose (inverse of :meth:`to_slave`)."""
        return (np.asarray(slave_pos, dtype=float) - self.offset) / self._s

    def to_device_force(self, slave_force) -> np.ndarray:
        """(…, 3) force on the slave tip (N, world frame) -> force on the hand (N)."""
        return np.asarray(slave_force, dtype=float) * self.force_scale
