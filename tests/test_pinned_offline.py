"""A seeded offline run (lee2010, seed 1) gives the same summary to the last digit.

It pins behaviour across restructurings: moving code must not move a number.
When a change is *meant* to move the numbers, it lands on its own with its
reason, and re-pins with ``python tests/test_pinned_offline.py``. Numbers agree to
a relative 1e-9, not to the last bit: numpy's SIMD ``exp`` rounds differently on
another CPU kind (an AMD EPYC moves the RLS baseline's figures by 4e-11), while a
change of behaviour moves them by far more.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

PIN = Path(__file__).parent / "data" / "pinned_offline_lee2010_seed1.json"
REL = 1e-9


def pinned_summary() -> dict:
    from dashboards.runs.offline import OfflineConfig, run
    r = run(OfflineConfig(seed=1))
    r.pop("wall_time_s")                      # the two fields that are not functions of the seed
    r.pop("tick_cost_us")
    return json.loads(json.dumps(r))          # tuples -> lists, as in the file


def test_seeded_offline_summary_is_unchanged():
    diff = _first_differences(json.loads(PIN.read_text()), pinned_summary())
    if diff:
        raise AssertionError("the seeded offline summary moved:\n  " + "\n  ".join(diff))


def _first_differences(a, b, path="", out=None, most=12):
    out = [] if out is None else out
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if len(out) >= most:
                break
            _first_differences(a.get(k, "<missing>"), b.get(k, "<missing>"), f"{path}/{k}", out, most)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            _first_differences(x, y, f"{path}[{i}]", out, most)
    elif isinstance(a, float) and isinstance(b, float):
        if not (a == b or math.isclose(a, b, rel_tol=REL)):
            out.append(f"{path}: pinned {a!r}, now {b!r}")
    elif a != b:
        out.append(f"{path}: pinned {a!r}, now {b!r}")
    return out


if __name__ == "__main__":
    PIN.parent.mkdir(exist_ok=True)
    PIN.write_text(json.dumps(pinned_summary(), indent=1, sort_keys=True) + "\n")
    print(f"re-pinned {PIN}")
