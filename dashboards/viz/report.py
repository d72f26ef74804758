"""Markdown tables of run summaries, in the paper's display units (mm, mN)."""
from __future__ import annotations

import statistics

#: stream -> (summary side, display unit, factor from SI)
STREAMS = {"motion": ("slave", "mm", 1e3), "force": ("master", "mN", 1e3)}


def _fmt(v, factor=1.0, square=False, digits=3):
    if v is None:
        return "–"
    return f"{v * (factor ** 2 if square else factor):.{digits}g}"


def predictor_table(summary: dict, stream: str) -> str:
    """One stream's predictors: RMSE/MAE/MSE in full-delay, paper one-step and 3.0–3.5 s window."""
    _, unit, k = STREAMS[stream]
    rows = [f"| {stream} predictor | full RMSE ({unit}) | full MAE ({unit}) | full MSE ({unit}²) "
            f"| one-step RMSE ({unit}) | 3.0–3.5 s RMSE ({unit}) | vs hold (full RMSE) |",
            "|---|---|---|---|---|---|---|"]
    ratios = hold_ratios(summary)
    for name, e in summary.get("predictors", {}).items():
        full, one, win = e.get("full", {}), e.get("one_step", {}), e.get("window", {})
        ratio = f"{ratios[name]:.2f}×" if name in ratios else "–"
        rows.append(f"| {name} | {_fmt(full.get('rmse'), k)} | {_fmt(full.get('mae'), k)} "
                    f"| {_fmt(full.get('mse'), k, square=True)} | {_fmt(one.get('rmse'), k)} "
                    f"| {_fmt(win.get('rmse'), k)} | {ratio} |")
    return "\n".join(rows)


def hold_ratios(summary: dict) -> dict:
    """{predictor: full-delay RMSE / hold-last's} of one stream's summary (the figure the docs quote)."""
    preds = summary.get("predictors", {})
    hold = (preds.get("hold", {}).get("full") or {}).get("rmse")
    return {name: e["full"]["rmse"] / hold for name, e in preds.items()
            if hold and (e.get("full") or {}).get("rmse") is not None}


def seeds_markdown(results: list) -> str:
    """Demos on several seeds: each force and motion predictor against hold-last per seed, their mean,
    and what the loops did (overruns, period error p99 and tick work p99, with their medians; the
    slave's periods caught up after late ticks)."""
    force = [hold_ratios(r["master"]) for r in results]
    motion = [hold_ratios(r["slave"]) for r in results]
    fnames = [n for n in force[0] if n != "hold"]
    mnames = [n for n in motion[0] if n != "hold"]
    head = ("| seed | " + " | ".join(f"{n} (force)" for n in fnames) + " | "
            + " | ".join(f"{n} (motion)" for n in mnames)
            + " | overruns master / slave | period error p99 master / slave (µs) "
            + "| tick work p99 master / slave (µs) | slave late periods |")
    lines = ["Full-delay RMSE / hold-last's, per seed.", "", head, "|---" * (len(fnames) + len(mnames) + 5) + "|"]

    def loop(r, side, what):
        lp = r[side].get("loop", {})
        return lp.get("overruns") if what == "overruns" else (lp.get(what) or {}).get("p99")

    def slash(values):                    # counts and µs, whole
        return " / ".join("–" if v is None else f"{v:.0f}" for v in values)
    for r, f, m in zip(results, force, motion):
        lines.append(f"| {r['seed']} | " + " | ".join(_fmt(f.get(n)) for n in fnames) + " | "
                     + " | ".join(_fmt(m.get(n)) for n in mnames)
                     + f" | {slash(loop(r, s, 'overruns') for s in ('master', 'slave'))} "
                     f"| {slash(loop(r, s, 'period_error_us') for s in ('master', 'slave'))} "
                     f"| {slash(loop(r, s, 'work_us') for s in ('master', 'slave'))} "
                     f"| {r['slave'].get('late_periods', '–')} |")

    def mean(rows, n):
        v = [x[n] for x in rows if n in x]
        return sum(v) / len(v) if v else None

    def median(side, what):
        v = [x for x in (loop(r, side, what) for r in results) if x is not None]
        return statistics.median(v) if v else None
    lines.append("| **mean** | " + " | ".join(f"**{_fmt(mean(force, n))}**" for n in fnames) + " | "
                 + " | ".join(_fmt(mean(motion, n)) for n in mnames)
                 + f" | median {slash(median(s, 'overruns') for s in ('master', 'slave'))} "
                 f"| median {slash(median(s, 'period_error_us') for s in ('master', 'slave'))} "
                 f"| median {slash(median(s, 'work_us') for s in ('master', 'slave'))} | |")
    return "\n".join(lines)


def _or_dash(v) -> str:
    return "–" if v is None else str(v)


def run_markdown(result: dict) -> str:
    """The demo's summary.md: errors per stream and predictor, delay, losses, loop timing."""
    m, s = result["master"], result["slave"]
    lines = [f"# telepredict run {result.get('run', '')}".rstrip(), "",
             f"scenario **{result.get('scenario')}**, seed {result.get('seed')}, "
             f"{result.get('particles')} particles, {result.get('mode', 'live')} mode, "
             f"{result.get('duration_s', 0):.1f} s", "",
             "Errors are against the true remote signal (3-D tip position for motion, roll apart; "
             "3-D force). *full* = prediction of the current value x̂(k|k−n); *one-step* = the paper's "
             "x̂(k−n+1|k−n); hold = last sample, no prediction.", "",
             predictor_table(s, "motion"), "", predictor_table(m, "force"), "",
             "Both directions are counted over the same window: the master's BYE ends the run, and the "
             "slave streams force only until it arrives. *lost* are sequence gaps between received "
             "samples; *in flight at the end* = sent − received − lost: samples after the last one "
             "received (about a round trip's worth: the BYE's way there and the last samples' way back).", "",
             "| link | samples sent | received | lost (gaps) | in flight at the end | late (ignored) "
             "| delay mean / p99 / max (ms) |",
             "|---|---|---|---|---|---|---|"]
    for label, side in (("motion master→slave", s), ("force slave→master", m)):
        smp, d = side.get("samples", {}), side.get("delay_ms", {})
        sent = (m if side is s else s).get("samples", {}).get("sent")
        got, lost = smp.get("received"), smp.get("lost")
        tail = sent - got - lost if None not in (sent, got, lost) else None
        lines.append(f"| {label} | {_or_dash(sent)} | {_or_dash(got)} | {_or_dash(lost)} | {_or_dash(tail)} "
                     f"| {smp.get('late', '–')} "
                     f"| {_fmt(d.get('mean'))} / {_fmt(d.get('p99'))} / {_fmt(d.get('max'))} |")
    loops = [(n, x.get("loop")) for n, x in (("master", m), ("slave", s)) if x.get("loop")]
    if loops:
        lines += ["", "| loop | rate (Hz) | period error p50 / p99 / max (µs) | tick work p50 / p99 / max (µs) "
                      "| overruns |", "|---|---|---|---|---|"]
        for name, lp in loops:
            pe, w = lp.get("period_error_us", {}), lp.get("work_us") or {}
            lines.append(f"| {name} | {lp.get('rate_hz')} | {_fmt(pe.get('p50'))} / {_fmt(pe.get('p99'))} "
                         f"/ {_fmt(pe.get('max'))} | {_fmt(w.get('p50'))} / {_fmt(w.get('p99'))} / {_fmt(w.get('max'))} "
                         f"| {lp.get('overruns')} |")
    contact = s.get("contact")
    if contact:
        lines += ["", f"Contact: {contact.get('ticks')} ms in contact, peak force "
                      f"{_fmt(contact.get('max_force_n'))} N."]
    tracking = (s.get("arm") or {}).get("tracking") or {}
    if tracking.get("free_rmse_m") is not None:
        lines += ["", f"Tip vs the operator's hand: {_fmt(tracking['free_rmse_m'] * 1e3)} mm RMS in free space, "
                      f"{_fmt(tracking['all_rmse_m'] * 1e3)} mm overall (the wall holds the tip back in a press)."]
    return "\n".join(lines) + "\n"
