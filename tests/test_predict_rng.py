"""The kernels' fast random stream: distribution checks and reproducibility from the seed."""
import numpy as np
from scipy import stats

from predict._rng import FastRNG


def test_fast_normals_are_standard_normal():
    z = FastRNG(np.random.default_rng(7)).standard_normal(400_000)
    assert abs(z.mean()) < 5 / np.sqrt(z.size) and abs(z.var() - 1) < 5 * np.sqrt(2 / z.size)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    tail = (np.abs(z) > 3.5).mean()                     # the ziggurat's tail path
    assert abs(tail - 2 * stats.norm.sf(3.5)) < 5 * np.sqrt(2 * stats.norm.sf(3.5) / z.size)


def test_fast_uniforms_and_seeding():
    u = FastRNG(np.random.default_rng(8)).random(200_000)
    assert 0 <= u.min() and u.max() < 1 and stats.kstest(u, "uniform").pvalue > 1e-3
    a, b = FastRNG(np.random.default_rng(3)), FastRNG(np.random.default_rng(3))
    assert np.array_equal(a.standard_normal(100), b.standard_normal(100))
    assert not np.array_equal(a.standard_normal(100), FastRNG(np.random.default_rng(4)).standard_normal(100))
    c = a.copy()
    assert np.array_equal(a.random(10), c.random(10))
