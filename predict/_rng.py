"""A fast per-filter random stream for the kernels: splitmix64 + Marsaglia-Tsang ziggurat in numba.

numpy's bulk standard_normal costs ~7-14 ns a draw and is the floor of a CV particle
filter (two normals per particle); this stream costs ~2-3 ns.  It is seeded from the
filter's own numpy Generator, so every filter stays reproducible from its seed;
everything except standard_normal/random is delegated to that Generator.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

_M1 = 2147483648.0


def _tables():
    kn, wn, fn = np.zeros(128, np.int64), np.zeros(128), np.zeros(128)
    dn = tn = 3.442619855899
    vn = 9.91256303526217e-3
    q = vn / math.exp(-0.5 * dn * dn)
    kn[0], kn[1] = int((dn / q) * _M1), 0
    wn[0], wn[127] = q / _M1, dn / _M1
    fn[0], fn[127] = 1.0, math.exp(-0.5 * dn * dn)
    for i in range(126, 0, -1):
        dn = math.sqrt(-2.0 * math.log(vn / dn + math.exp(-0.5 * dn * dn)))
        kn[i + 1] = int((dn / tn) * _M1)
        tn = dn
        fn[i] = math.exp(-0.5 * dn * dn)
        wn[i] = dn / _M1
    return kn, wn, fn


KN, WN, FN = _tables()


@njit(cache=True, inline="always")
def _next(s):
    s[0] += uint64(0x9E3779B97F4A7C15)
    z = s[0]
    z = (z ^ (z >> uint64(30))) * uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> uint64(27))) * uint64(0x94D049BB133111EB)
    return z ^ (z >> uint64(31))


@njit(cache=True, inline="always")
def _uni(s):
    return (_next(s) >> uint64(11)) * (1.0 / 9007199254740992.0)      # [0, 1), 53 bits


@njit(cache=True, inline="always")
def _i32(s):
    v = np.int64(_next(s) >> uint64(32))
    return v - 4294967296 if v >= 2147483648 else v


@njit(cache=True, inline="always")
def _mix(x):
    z = (x ^ (x >> uint64(30))) * uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> uint64(27))) * uint64(0x94D049BB133111EB)
    return z ^ (z >> uint64(31))


_GOLDEN = 0x9E3779B97F4A7C15
_U53 = 1.0 / 9007199254740992.0


# The fill loops carry the splitmix64 counter in a local (a register) and store it back once: the same
# stream as _next/_uni/_i32 (tests check it), ~1.7x faster than updating s[0] on every draw.
@njit(cache=True)
def fill_uniform(s, out):
    x = s[0]
    G = uint64(_GOLDEN)
    for i in range(out.shape[0]):
        x += G
        out[i] = (_mix(x) >> uint64(11)) * _U53
    s[0] = x


@njit(cache=True)
def fill_normal(s, out):
    kn, wn, fn = KN, WN, FN                           # globals: frozen into the compiled code
    r = 3.442620
    x = s[0]
    G = uint64(_GOLDEN)
    for i in range(out.shape[0]):
        x += G
        v = np.int64(_mix(x) >> uint64(32))
        hz = v - 4294967296 if v >= 2147483648 else v
        iz = hz & 127
        if abs(hz) < kn[iz]:
            out[i] = hz * wn[iz]
            continue
        while True:                                   # the rare slow path (~1.5 %)
            xx = hz * wn[iz]
            if iz == 0:
                while True:
                    x += G
                    xx = -math.log(1.0 - (_mix(x) >> uint64(11)) * _U53) * 0.2904764
                    x += G
                    yy = -math.log(1.0 - (_mix(x) >> uint64(11)) * _U53)
                    if yy + yy >= xx * xx:
                        break
                out[i] = r + xx if hz > 0 else -r - xx
                break
            x += G
            if fn[iz] + ((_mix(x) >> uint64(11)) * _U53) * (fn[iz - 1] - fn[iz]) < math.exp(-0.5 * xx * xx):
                out[i] = xx
                break
            x += G
            v = np.int64(_mix(x) >> uint64(32))
            hz = v - 4294967296 if v >= 2147483648 else v
            iz = hz & 127
            if abs(hz) < kn[iz]:
                out[i] = hz * wn[iz]
                break
    s[0] = x


class FastRNG:
    """Generator-like: fast standard_normal(size) and random(size); the rest from `gen`."""

    def __init__(self, gen: np.random.Generator):
        self.gen = gen
        self.state = gen.integers(0, 2 ** 63, size=1, dtype=np.uint64)

    def standard_normal(self, size=None):
        out = np.empty(1 if size is None else size)
        fill_normal(self.state, out.reshape(-1))
        return out[0] if size is None else out

    def random(self, size=None):
        out = np.empty(1 if size is None else size)
        fill_uniform(self.state, out.reshape(-1))
        return out[0] if size is None else out

    def __getattr__(self, name):
        if name == "gen":                  # not set yet (unpickling): no recursion through __getattr__
            raise AttributeError(name)
        return getattr(self.gen, name)
