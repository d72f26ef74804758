"""Prediction error metrics: MSE (unit^2), RMSE, MAE; rows are samples, dim>1 uses the row's Euclidean norm."""
from __future__ import annotations

import bisect
import collections

import numpy as np


#: median |difference| of consecutive samples of white Gaussian noise, in noise sds: 0.6745 sqrt 2
MAD_DIFF = 0.6745 * 2 ** 0.5


def diff_noise_sd(abs_diffs, pooled: bool = False):
    """The sensor noise's sd from |differences| of consecutive samples (rows): their median / (0.6745 sqrt 2),
    a MAD that the signal's own steps barely move. Per column (an array), or one float over all with
    ``pooled``. The median is one np.partition (np.median's wrapper cost more than the median)."""
    a = np.asarray(abs_diffs, dtype=float)
    a = a.reshape(-1, 1) if pooled else a.reshape(a.shape[0], -1)
    n, h = a.shape[0], a.shape[0] // 2
    if n % 2:
        med = np.partition(a, h, axis=0)[h]
    else:
        p = np.partition(a, (h - 1, h), axis=0)
        med = (p[h - 1] + p[h]) / 2
    sd = med / MAD_DIFF
    return float(sd[0]) if pooled else sd


class WindowNoiseSd:
    """diff_noise_sd over the newest ``window`` |differences| per column, kept up to date one row at a time:
    each column's window is a sorted list (bisect), so a row costs O(window) memory moves instead of a
    partition. The RLS baseline needs the estimate at every sample of a 1 kHz loop."""

    def __init__(self, columns: int, window: int):
        self.window = int(window)
        self._ring = [collections.deque() for _ in range(columns)]
        self._sorted = [[] for _ in range(columns)]

    def __len__(self) -> int:
        return len(self._ring[0])

    def add(self, abs_diffs) -> None:
        for ring, srt, d in zip(self._ring, self._sorted, abs_diffs):
            if len(ring) == self.window:
                del srt[bisect.bisect_left(srt, ring.popleft())]
            ring.append(d)
            bisect.insort(srt, d)

    def sd(self) -> list:
        """Per column (Python floats), the same numbers as diff_noise_sd of the window's rows."""
        n, h = len(self), len(self) // 2
        return [(s[h] if n % 2 else (s[h - 1] + s[h]) / 2) / MAD_DIFF for s in self._sorted]


def errors(pred, truth) -> dict:
    """{'mse', 'rmse', 'mae', 'n'} over rows whose prediction and truth are finite."""
    p, t = np.asarray(pred, dtype=float), np.asarray(truth, dtype=float)
    if p.shape != t.shape:
        raise ValueError(f"pred shape {p.shape} != truth shape {t.shape}")
    e = (p - t).reshape(p.shape[0], -1) if p.ndim else (p - t).reshape(1, 1)
    e = np.linalg.norm(e, axis=1)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {"mse": float("nan"), "rmse": float("nan"), "mae": float("nan"), "n": 0}
    mse = float(np.mean(e ** 2))
    return {"mse": mse, "rmse": mse ** 0.5, "mae": float(np.mean(e)), "n": int(e.size)}


def window(times, pred, truth, start=None, stop=None) -> dict:
    """errors() over rows with start <= time < stop (None = open end), e.g. the paper's 3.0-3.5 s."""
    t = np.asarray(times, dtype=float)
    sel = np.ones(t.shape, dtype=bool)
    if start is not None:
        sel &= t >= start
    if stop is not None:
        sel &= t < stop
    return errors(np.asarray(pred)[sel], np.asarray(truth)[sel])
