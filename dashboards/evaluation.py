"""Scoring predictions against a ground truth that arrives later.

In this simulation each sample carries its true value (flagged as truth, never
fed to a predictor). A receiver logs every prediction it makes at tick time
(full delay compensation, x̂(k|k-n)) and, once per received sample, the
paper's one-step prediction x̂(k-n+1|k-n) for the next sample time. At the end
the 1 kHz prediction log is interpolated at the truth's sample times (the
prediction log is dense, the truth may be 50 Hz) and scored there.

Errors of vector signals are per-row Euclidean norms (predict.metrics.errors);
for 4-DoF motion the position (x, y, z) is scored in metres and roll apart.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from predict.metrics import errors

#: The paper's window of largest delay, seconds after the run's origin.
PAPER_WINDOW = (3.0, 3.5)


class _Log:
    """Append-only (t, value-row) log with amortised O(1) appends."""

    def __init__(self, dim: int, capacity: int = 1024):
        self.t = np.empty(capacity)
        self.v = np.empty((capacity, dim))
        self.n = 0

    def append(self, t: float, value) -> None:
        if self.n == len(self.t):
            self.t = np.resize(self.t, 2 * self.n)
            self.v = np.resize(self.v, (2 * self.n, self.v.shape[1]))
        self.t[self.n] = t
        self.v[self.n] = value
        self.n += 1

    def append_parts(self, t: float, parts, width: int) -> None:
        """One row made of ``parts`` (each ``width`` wide), without concatenating them first."""
        if self.n == len(self.t):
            self.t = np.resize(self.t, 2 * self.n)
            self.v = np.resize(self.v, (2 * self.n, self.v.shape[1]))
        self.t[self.n] = t
        row = self.v[self.n]
        for k, part in enumerate(parts):
            row[k * width:(k + 1) * width] = part
        self.n += 1

    def arrays(self, cols: slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        order = np.argsort(self.t[: self.n], kind="stable")
        return self.t[: self.n][order], self.v[: self.n, cols][order]


def _interp_rows(t_query: np.ndarray, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t_query, t, v[:, j]) for j in range(v.shape[1])])


@dataclass
class StreamEvaluator:
    """Collects truth and predictions of one stream and scores them.

    ``groups`` names the column groups scored separately, e.g.
    ``{"position": slice(0, 3), "roll": slice(3, 4)}`` for motion.
    """

    names: list[str]
    dim: int
    groups: dict[str, slice] = field(default_factory=dict)
    truth: _Log = field(init=False)
    full: _Log = field(init=False)
    one_step: _Log = field(init=False)

    def __post_init__(self):
        self.truth = _Log(self.dim)
        self.full = _Log(self.dim * len(self.names))        # all predictors side by side, one row a tick
        self.one_step = _Log(self.dim * len(self.names))
        if not self.groups:
            self.groups = {"all": slice(0, self.dim)}

    def add_truth(self, t: float, value) -> None:
        self.truth.append(t, value)

    def add_predictions(self, t: float, estimates: dict) -> None:
        """Every predictor's full-delay estimate made at tick ``t`` (a dict name -> value)."""
        self.full.append_parts(t, (estimates[n] for n in self.names), self.dim)

    def add_one_steps(self, t_target: float, estimates: dict) -> None:
        """Every predictor's one-step estimate for the next sample time ``t_target``."""
        self.one_step.append_parts(t_target, (estimates[n] for n in self.names), self.dim)

    def _cols(self, name: str) -> slice:
        k = self.names.index(name)
        return slice(k * self.dim, (k + 1) * self.dim)

    def _score(self, log: _Log, cols: slice, t_true, v_true, window) -> dict | None:
        if log.n < 2 or len(t_true) == 0:
            return None
        t_pred, v_pred = log.arrays(cols)
        inside = (t_true >= t_pred[0]) & (t_true <= t_pred[-1])
        if window is not None:
            inside &= (t_true >= window[0]) & (t_true <= window[1])
        if inside.sum() < 1:
            return None
        est = _interp_rows(t_true[inside], t_pred, v_pred)
        out = {}
        for gname, cols in self.groups.items():
            out[gname] = errors(est[:, cols], v_true[inside][:, cols])
        out["n"] = int(inside.sum())
        return out

    def scores(self, origin: float, window=PAPER_WINDOW) -> dict:
        """Per predictor: full-delay, paper one-step and windowed (full-delay) errors.

        Each entry is ``{group: {"mse", "rmse", "mae"}, "n": samples}``; the first
        group's figures are also lifted to the top level for the summary layout.
        """
        t_true, v_true = self.truth.arrays()
        win = (origin + window[0], origin + window[1])
        result = {}
        for name in self.names:
            entry = {}
            cols = self._cols(name)
            for mode, log, w in (("full", self.full, None),
                                 ("one_step", self.one_step, None),
                                 ("window", self.full, win)):
                s = self._score(log, cols, t_true, v_true, w)
                entry[mode] = _flatten(s, next(iter(self.groups)))
            result[name] = entry
        return result

    def series(self) -> dict:
        """All logs as arrays (for reports and figures)."""
        out = {"truth": self.truth.arrays()}
        for n in self.names:
            out[f"full/{n}"] = self.full.arrays(self._cols(n))
            out[f"one_step/{n}"] = self.one_step.arrays(self._cols(n))
        return out


def _flatten(s: dict | None, main_group: str) -> dict:
    if s is None:
        return {"mse": None, "rmse": None, "mae": None, "n": 0}
    out = dict(s[main_group])
    out["n"] = s["n"]
    for g, v in s.items():
        if g not in (main_group, "n"):
            out[g] = v
    return out
