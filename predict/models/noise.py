"""Noise laws (observation and Levy state noise) and a blocked per-tick noise stream."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


#: the last three slots of a law's kernel code when it has no outlier mixture (see GammaNoise.code)
NO_MIXTURE = (-math.inf, 1.0, 0.0)


@dataclass(frozen=True)
class GaussianNoise:
    """Zero-mean Gaussian N(0, sigma^2)."""

    sigma: float

    def __post_init__(self):
        if not (self.sigma > 0 and math.isfinite(self.sigma)):
            raise ValueError(f"GaussianNoise sigma must be > 0 and finite, got {self.sigma}")

    @property
    def mean(self) -> float:
        return 0.0

    @property
    def var(self) -> float:
        return self.sigma ** 2

    def sample(self, rng: np.random.Generator, size=None):
        return self.sigma * rng.standard_normal(size)

    def sample_sum(self, rng: np.random.Generator, n: float, size=None):
        """Sum of n i.i.d. draws (n may be fractional: Brownian increment)."""
        return (self.sigma * math.sqrt(max(n, 0.0))) * rng.standard_normal(size)

    def logpdf(self, x):
        return -0.5 * (np.asarray(x) / self.sigma) ** 2 - math.log(self.sigma * math.sqrt(2 * math.pi))

    @property
    def spec(self) -> str:
        """The law as ``predict replay --obs-noise`` and a --params file take it."""
        return f"gaussian:{self.sigma!r}"

    def code(self, n=1.0):
        """Kernel code of the n-step sum (see _kernels)."""
        sd = self.sigma * math.sqrt(max(n, 0.0))
        return np.array([0.0, sd, 0.0, 0.0, math.log(sd * math.sqrt(2 * math.pi)) if sd > 0 else 0.0, *NO_MIXTURE])


@dataclass(frozen=True)
class GammaNoise:
    """Gamma(shape alpha, scale theta) noise; density x^(a-1) e^(-x/theta) / (Gamma(a) theta^a).

    centred=True (default) subtracts the mean alpha*theta so the noise is zero-mean
    but still right-skewed; centred=False is the paper's literal one-sided law (x >= 0).
    The paper's beta is ambiguous (rate in its formula, scale in its text): here
    it is only ever `scale`; see docs/predict.md for the per-stream SI defaults.

    outliers > 0 makes the law a mixture: that fraction of the density is a Gaussian of the same mean
    and variance. A filter's likelihood needs it when its model may err: the Gamma's support is
    bounded below, so one sample beyond every particle's bound would leave no particle possible.
    """

    shape: float
    scale: float
    centred: bool = True
    outliers: float = 0.0

    def __post_init__(self):
        for name in ("shape", "scale"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"GammaNoise {name} must be > 0 and finite, got {v}")
        if not 0.0 <= self.outliers < 1.0:
            raise ValueError(f"GammaNoise outliers must be in [0, 1), got {self.outliers}")

    @property
    def offset(self) -> float:
        return self.shape * self.scale if self.centred else 0.0

    @property
    def mean(self) -> float:
        return 0.0 if self.centred else self.shape * self.scale

    @property
    def var(self) -> float:
        return self.shape * self.scale ** 2

    def sample(self, rng: np.random.Generator, size=None):
        x = rng.gamma(self.shape, self.scale, size) - self.offset
        if self.outliers:
            mixed = rng.random(size) < self.outliers
            x = np.where(mixed, self.mean + math.sqrt(self.var) * rng.standard_normal(size), x)
        return x

    def sample_sum(self, rng: np.random.Generator, n: float, size=None):
        """Sum of n i.i.d. draws in one draw: Gamma(n*shape, scale) (Gamma process for fractional n)."""
        if n <= 0:
            return np.zeros(size)
        return rng.gamma(n * self.shape, self.scale, size) - n * self.offset

    def logpdf(self, x):
        from scipy.special import gammaln          # here: importing scipy.special costs ~0.3 s

        z = np.asarray(x, dtype=float) + self.offset
        a, th = self.shape, self.scale
        with np.errstate(divide="ignore", invalid="ignore"):
            lp = (a - 1) * np.log(np.where(z > 0, z, 1.0)) - z / th - a * math.log(th) - gammaln(a)
        lp = np.where(z > 0, lp, -np.inf)
        if not self.outliers:
            return lp
        sd = math.sqrt(self.var)
        lg = -0.5 * ((np.asarray(x, dtype=float) - self.mean) / sd) ** 2 - math.log(sd * math.sqrt(2 * math.pi))
        return np.logaddexp(math.log1p(-self.outliers) + lp, math.log(self.outliers) + lg)

    @property
    def spec(self) -> str:
        """The law as ``predict replay --obs-noise`` and a --params file take it."""
        return (f"gamma:{self.shape!r}:{self.scale!r}" + ("" if self.centred else ":literal")
                + (f":outliers={self.outliers!r}" if self.outliers else ""))

    def code(self, n=1.0):
        """Kernel code of the n-step sum Gamma(n*shape, scale) (see _kernels); last, the outlier mixture's
        log-weight with its Gaussian's normaliser, its sd and mean (the mixture is the one-step likelihood's only)."""
        a = n * self.shape
        lc = a * math.log(self.scale) + math.lgamma(a) if a > 0 else 0.0
        if not self.outliers:
            return np.array([1.0, a, self.scale, n * self.offset, lc, *NO_MIXTURE])
        sd = math.sqrt(self.var)
        return np.array([1.0, a, self.scale, n * self.offset, lc - math.log1p(-self.outliers),
                         math.log(self.outliers) - math.log(sd * math.sqrt(2 * math.pi)), sd, self.mean])


def noise_or_gaussian(law, sigma: float):
    """``law``, or GaussianNoise(sigma) when it is None (a model's default observation noise)."""
    return GaussianNoise(sigma) if law is None else law


class NoiseStream:
    """``law.sample(rng, dim)`` once per call, drawn ``block`` rows at a time.

    A Generator produces variates sequentially, so a (block, dim) draw holds the
    same values as block draws of dim (tests check it for both laws): the stream
    is the per-tick draw, without numpy's per-call cost on every tick. The rows
    it returns are read-only views.
    """

    def __init__(self, law, rng: np.random.Generator, dim: int, block: int = 1024):
        for name, v in (("dim", dim), ("block", block)):
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"NoiseStream {name} must be a positive integer, got {v!r}")
        self.law, self.rng, self.dim, self.block = law, rng, int(dim), int(block)
        self._rows = np.empty((0, self.dim))
        self._i = 0

    def next(self) -> np.ndarray:
        """The next ``dim`` values of the stream, shape (dim,)."""
        if self._i == len(self._rows):
            self._rows = np.asarray(self.law.sample(self.rng, (self.block, self.dim)), dtype=float)
            self._rows.flags.writeable = False
            self._i = 0
        self._i += 1
        return self._rows[self._i - 1]
