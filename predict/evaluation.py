"""Scoring predictions against a ground truth that arrives later, online and in bounded memory.

In this simulation each sample carries its true value (flagged as truth, never
fed to a predictor). A receiver hands the evaluator, at every tick, each
predictor's estimate of the current value (full delay compensation, x̂(k|k−n)),
and with every received sample its truth and, optionally, each predictor's
estimate *for that sample's own time made before the sample was observed* —
the paper's one-step prediction x̂(k−n+1|k−n), scored exactly at its target
time, with no interpolation.

A truth is scored against the full-delay estimates as soon as it arrives: those
of the newest tick at or before its sample time, from a ring of the newest
``keep`` ticks, i.e. what the receiver was rendering or commanding at that
moment. Causal on purpose: interpolating towards the next tick, as before
2026-12-21, handed every predictor samples that arrived after the truth's time,
and live, where ticks are late or skipped, it flattered hold-last most (its
force RMSE 7 % low on a lee2010 demo, docs/predict.md). On a run whose truths
fall on its ticks (every offline run) the two rules agree exactly.

Only running sums are kept — per predictor and column group: n, Σe², Σ|e| — in
total, in the paper's window, and in bins of ``bin_s`` seconds over the first
``bin_span_s`` seconds (with each bin's mean delay, to find a run's own
largest-delay window). Memory does not grow with the run. With ``record=True``
(offline figures) every row is also kept, for :meth:`series`.

Errors of vector signals are per-row Euclidean norms (as predict.metrics.errors);
for 4-DoF motion the position (x, y, z) is scored in metres and roll apart.
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

#: The paper's window of largest delay, seconds after the run's origin.
PAPER_WINDOW = (3.0, 3.5)
#: Length of a run's own largest-delay window (as the paper's), seconds.
DELAY_WINDOW_S = 0.5


class _Log:
    """Append-only (t, value-row) log for ``record=True``; rows gathered as Python floats and moved
    into arrays a chunk at a time (a tick logs a few values, where numpy's per-call cost dominates)."""

    def __init__(self, dim: int, chunk: int = 256):
        self.dim, self.chunk = dim, chunk
        self.t = np.empty(1024)
        self.v = np.empty((1024, dim))
        self._n = 0
        self._t: list[float] = []
        self._v: list[float] = []

    def append(self, t: float, row: list[float]) -> None:
        self._t.append(t)
        self._v += row
        if len(self._t) == self.chunk:
            self._flush()

    def _flush(self) -> None:
        n, k = self._n, len(self._t)
        if n + k > len(self.t):
            cap = max(2 * len(self.t), n + k)
            self.t = np.resize(self.t, cap)
            self.v = np.resize(self.v, (cap, self.dim))
        self.t[n:n + k] = self._t
        self.v[n:n + k] = np.reshape(self._v, (k, self.dim))
        self._n = n + k
        self._t.clear()
        self._v.clear()

    def arrays(self, cols: slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        self._flush()
        order = np.argsort(self.t[: self._n], kind="stable")
        return self.t[: self._n][order], self.v[: self._n, cols][order]


@dataclass
class StreamEvaluator:
    """Scores every predictor of one stream online; see the module docstring.

    ``groups`` names the column groups scored separately, e.g.
    ``{"position": slice(0, 3), "roll": slice(3, 4)}`` for motion; the first is the
    headline. ``origin`` (the run's time zero, for the windows) is set by the owner
    before the first truth arrives.
    """

    names: list[str]
    dim: int
    groups: dict[str, slice] = field(default_factory=dict)
    keep: int = 8192                  # ticks of full-delay estimates held (8 s at 1 kHz: delays up to that)
    bin_s: float = 0.1
    bin_span_s: float = 600.0         # windows are found within the first 10 minutes of a run
    record: bool = False
    origin: float | None = None

    def __post_init__(self):
        if not self.groups:
            self.groups = {"all": slice(0, self.dim)}
        p, g = len(self.names), len(self.groups)
        self._width = p * self.dim
        self._ring_t = np.full(self.keep, np.nan)
        self._ring_v = np.zeros((self.keep, self._width))
        self._ticks = 0                                    # rows ever written (next slot = ticks % keep)
        self._early: collections.deque = collections.deque(maxlen=self.keep)   # truths newer than the last tick
        self._sums = {mode: np.zeros((p, g, 3)) for mode in ("full", "one_step", "window")}   # n, Σe², Σ|e|
        self._n_bins = int(math.ceil(self.bin_span_s / self.bin_s))
        self._bins = np.zeros((self._n_bins, p, g, 3))
        self._bin_delay = np.zeros((self._n_bins, 2))      # Σ delay, n
        self.unscored = 0                                  # truths older than the ring (or before any tick)
        self._group_mask = np.zeros((g, self.dim), dtype=bool)     # group x column: the column is scored in it
        for k, cols in enumerate(self.groups.values()):
            self._group_mask[k, cols] = True
        if self.record:
            self._truth_log = _Log(self.dim)
            self._full_log = _Log(self._width)
            self._one_step_log = _Log(self._width)

    # ------------------------------------------------------------------ feeding
    def add_predictions(self, t: float, estimates: dict) -> None:
        """Every predictor's full-delay estimate made at tick ``t`` (a dict name -> value)."""
        row = np.concatenate([np.asarray(estimates[n], dtype=float).reshape(self.dim) for n in self.names])
        i = self._ticks % self.keep
        self._ring_t[i] = t
        self._ring_v[i] = row
        self._ticks += 1
        if self.record:
            self._full_log.append(t, row.tolist())
        early = self._early
        while early and early[0][0] <= t:
            self._score_full(*early.popleft())

    def add_truth(self, t: float, value, arrival: float | None = None, one_step: dict | None = None) -> None:
        """The true value at sample time ``t`` (received at ``arrival``), and optionally each
        predictor's one-step estimate for ``t``, made before this sample was observed."""
        truth = np.array(value, dtype=float).reshape(self.dim)      # a copy: datagram views are read-only
        if self.record:
            self._truth_log.append(t, truth.tolist())
        if arrival is not None:
            b = self._bin(t)
            if b is not None:
                self._bin_delay[b] += (arrival - t, 1.0)
        if one_step is not None:
            est = np.concatenate([np.asarray(one_step[n], dtype=float).reshape(self.dim) for n in self.names])
            self._accumulate(self._sums["one_step"], est, truth)
            if self.record:
                self._one_step_log.append(t, est.tolist())
        if self._ticks and t > self._ring_t[(self._ticks - 1) % self.keep]:
            self._early.append((t, truth))                # newer than the last tick: score at the next
        else:
            self._score_full(t, truth)

    # ------------------------------------------------------------------ scoring
    def _score_full(self, t: float, truth: np.ndarray) -> None:
        row = self._estimate_at(t)
        if row is None:
            self.unscored += 1
            return
        self._accumulate(self._sums["full"], row, truth)
        if self.origin is not None:
            rel = t - self.origin
            if PAPER_WINDOW[0] <= rel <= PAPER_WINDOW[1]:
                self._accumulate(self._sums["window"], row, truth)
        b = self._bin(t)
        if b is not None:
            self._accumulate(self._bins[b], row, truth)

    def _estimate_at(self, t: float) -> np.ndarray | None:
        """The estimates in force at ``t``: the newest tick's at or before it; None outside the ring."""
        n = min(self._ticks, self.keep)
        if n == 0:
            return None
        first = self._ticks - n                            # logical index of the oldest row held
        rt = self._ring_t
        if t < rt[first % self.keep]:
            return None
        lo, hi = first, self._ticks - 1                    # rt is increasing in logical order
        while lo < hi:                                     # last logical index with time <= t
            mid = (lo + hi + 1) // 2
            if rt[mid % self.keep] <= t:
                lo = mid
            else:
                hi = mid - 1
        return self._ring_v[lo % self.keep]

    def _accumulate(self, acc: np.ndarray, est: np.ndarray, truth: np.ndarray) -> None:
        """Add one sample's errors to ``acc`` (predictors × groups × [n, Σe², Σ|e|])."""
        _add_errors(acc, est, truth, self._group_mask)

    def _bin(self, t: float) -> int | None:
        if self.origin is None:
            return None
        b = int((t - self.origin) // self.bin_s)
        return b if 0 <= b < self._n_bins else None

    # ------------------------------------------------------------------ results
    def delay_window(self, length: float = DELAY_WINDOW_S) -> tuple[float, float] | None:
        """This run's own window of largest mean delay (seconds after the origin), or None."""
        k = max(1, int(round(length / self.bin_s)))
        s, n = self._bin_delay[:, 0], self._bin_delay[:, 1]
        used = int(np.nonzero(n)[0][-1]) + 1 if n.any() else 0
        if used < k:
            return None
        cs, cn = np.concatenate([[0], np.cumsum(s[:used])]), np.concatenate([[0], np.cumsum(n[:used])])
        ws, wn = cs[k:] - cs[:-k], cn[k:] - cn[:-k]
        mean = np.where(wn > 0, ws / np.maximum(wn, 1), -np.inf)
        b = int(np.argmax(mean))
        return (b * self.bin_s, (b + k) * self.bin_s)

    def scores(self) -> dict:
        """Per predictor: full-delay, paper one-step, the paper's window (full-delay), and the run's
        own largest-delay window. Each is ``{"mse", "rmse", "mae", "n", <group>: {...}}``, the first
        group's figures at the top level."""
        modes = dict(self._sums)
        own = self.delay_window()
        if own is not None:
            b0, b1 = int(round(own[0] / self.bin_s)), int(round(own[1] / self.bin_s))
            modes["delay_window"] = self._bins[b0:b1].sum(axis=0)
        result = {}
        for p, name in enumerate(self.names):
            entry = {mode: _flatten(acc[p], list(self.groups)) for mode, acc in modes.items()}
            if own is not None:
                entry["delay_window"]["start_s"] = own[0]
            result[name] = entry
        return result

    def series(self) -> dict:
        """All rows as arrays (needs ``record=True``; for reports and figures)."""
        if not self.record:
            raise RuntimeError("StreamEvaluator(record=True) keeps the rows that series() returns")
        out = {"truth": self._truth_log.arrays()}
        for k, n in enumerate(self.names):
            cols = slice(k * self.dim, (k + 1) * self.dim)
            out[f"full/{n}"] = self._full_log.arrays(cols)
            out[f"one_step/{n}"] = self._one_step_log.arrays(cols)
        return out


@njit("void(f8[:, :, :], f8[:], f8[:], b1[:, :])", cache=True)
def _add_errors(acc, est, truth, mask):
    """acc[p, g] += (1, e², |e|) for predictor p and column group g (``mask[g]``), e² being the squared
    error over the group's columns of p's block of ``est``; a non-finite e² is not counted. Compiled
    (eagerly, at import): a receiver scores every truth against every predictor, three times, on its
    1 kHz loop, where the numpy version cost ~150 µs per truth."""
    d = truth.shape[0]
    for p in range(acc.shape[0]):
        for g in range(acc.shape[1]):
            e2 = 0.0
            for c in range(d):
                if mask[g, c]:
                    e = est[p * d + c] - truth[c]
                    e2 += e * e
            if math.isfinite(e2):
                acc[p, g, 0] += 1.0
                acc[p, g, 1] += e2
                acc[p, g, 2] += math.sqrt(e2)


def _errors(acc_row: np.ndarray) -> dict:
    n, s2, s1 = acc_row
    if n == 0:
        return {"mse": None, "rmse": None, "mae": None, "n": 0}
    mse = float(s2 / n)
    return {"mse": mse, "rmse": mse ** 0.5, "mae": float(s1 / n), "n": int(n)}


def _flatten(acc: np.ndarray, group_names: list[str]) -> dict:
    out = _errors(acc[0])
    for g, name in enumerate(group_names[1:], start=1):
        out[name] = _errors(acc[g])
    return out
