"""The calibrated model parameters, one dict per model: the one place the master, the slave and the
calibration read them from.

They were calibrated as docs/calibration.md describes (``python -m dashboards.runs.calibrate``,
offline lee2010 runs on seeds >= 100, never on the evaluation seeds 0-9) and are frozen here by hand.
"""
from __future__ import annotations

#: The master's signal-only force predictors (pf, kf, ekf on ``force``): the wall pushes along -x,
#: white-acceleration intensity q (N^2/s^3) on a force rate that forgets itself over tau_v (s).
FORCE: dict = {"side": (-1, 0, 0), "q": 1e6, "tau_v": 0.003}

#: The master's input-aware contact PF (pf_contact): a learned wall side on x, levels and friction on
#: y, z; ``k_max``, ``sigma`` and ``lag`` come from the calibration grid (the lag is a 15 ms lead: the
#: slave's impedance damps on the command's velocity), the rest are the fixed physics of the task.
CONTACT: dict = {"side": (float("nan"), 0, 0), "f_max": 8.0, "k_min": 100.0, "k_max": 600.0, "q_c": 1e-6,
                 "q_logk": 0.03, "q_b": 1.0, "lag": -0.015, "sigma": 1.5}

#: The slave's motion predictors, and the master's replica of the slave's command (which must use the
#: very same ones): white acceleration q (m^2/s^3) on a velocity that forgets itself over tau_v (s), so
#: extrapolations over the delay overshoot less where the operator stops.
MOTION: dict = {"q": 0.1, "tau_v": 0.3}

#: Every model's defaults by name (the cores' model_params layout; an offline run gives both sides all).
MODELS: dict = {"motion": MOTION, "force": FORCE, "contact": CONTACT}
