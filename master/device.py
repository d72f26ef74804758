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


_F64 = np.dtype(np.float64)


def _floats(x, n: int, what: str) -> list:
    """``x`` (n numbers) as a list of n floats, or a ValueError naming ``what``."""
    if type(x) is np.ndarray and x.shape == (n,) and x.dtype == _F64:
        return x.tolist()                     # the per-tick case, without a conversion
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,):
        raise ValueError(f"{what} must have {n} components, got {a.shape}")
    return a.tolist()


def _rint(v: float) -> float:
    """numpy.rint of one float: ties to even and the sign kept (also of a zero result)."""
    return math.copysign(round(v), v) if math.isfinite(v) else v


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
        self._res = [self.resolution] * 3 + [self.roll_resolution]
        self._inv = [1.0 / r if r > 0 else 1.0 for r in self._res]
        self.reset()

    def reset(self) -> None:
        self.heat = 0.0                       # EWMA of |F|^2 (N^2)
        self._last = [0.0] * 4                # the last good pose (floats, see clamp())
        self.last_force = np.zeros(3)
        self.counters = {"clamped": 0, "nonfinite_position": 0, "nonfinite_force": 0,
                         "peak_limited": 0, "thermal_limited": 0, "rendered": 0}

    # ------------------------------------------------------------------ position
    # Poses are handled as lists of 4 floats inside: numpy's per-call cost dominates at (4,).
    @property
    def last_position(self) -> np.ndarray:
        """The last good (finite, clamped) pose."""
        return np.array(self._last)

    def clamp(self, pos) -> np.ndarray:
        """Clamp a pose (x, y, z, roll) to the workspace. Non-finite -> last good pose."""
        return np.array(self._clamp(_floats(pos, 4, "HapticDevice.clamp: pos")))

    def quantise(self, pos) -> np.ndarray:
        """Round to the encoder resolution (0.023 mm; roll 2 pi / 4096)."""
        return np.array(self._quantise(_floats(pos, 4, "HapticDevice.quantise: pos")))

    def read(self, pos) -> np.ndarray:
        """What the device's encoders report for a hand pose: clamp, then quantise."""
        return np.array(self._quantise(self._clamp(_floats(pos, 4, "HapticDevice.read: pos"))))

    def _clamp(self, x: list) -> list:
        """clamp() on a list of floats; keeps last_position and the counters (do not change the list)."""
        if not math.isfinite(x[0] + x[1] + x[2] + x[3]):
            self.counters["nonfinite_position"] += 1
            return self._last
        c = [lo if v < lo else hi if v > hi else v for v, lo, hi in zip(x, self._lo, self._hi)]
        if c != x:
            self.counters["clamped"] += 1
        self._last = c
        return c

    def _quantise(self, x: list) -> list:
        """quantise() on a list of floats (a zero resolution leaves that axis as it is)."""
        return [_rint(v * inv) * res if res > 0 else v for v, inv, res in zip(x, self._inv, self._res)]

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
        x, y, z = _floats(force, 3, "HapticDevice.render: force (N)")    # float math: see clamp()
        self.counters["rendered"] += 1
        mag = math.sqrt(x * x + y * y + z * z)
        if not math.isfinite(mag):
            self.counters["nonfinite_force"] += 1
            x = y = z = mag = 0.0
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
            k = limit / mag
            x, y, z = x * k, y * k, z * k
            mag = limit
        self.heat = (1.0 - a) * self.heat + a * mag * mag
        self.last_force = f = np.array([x, y, z])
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
