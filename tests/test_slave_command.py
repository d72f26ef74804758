"""The command blender spreads each new-sample jump over `blend` seconds and leaves smooth estimates alone."""
import numpy as np
import pytest

from slave.command import CommandBlender


def test_jump_is_spread_linearly_and_then_passes_through():
    b = CommandBlender(0.02)
    dt = 1e-3
    out = [b(0.0, np.array([0.0]), 1)]
    for k in range(1, 41):                       # estimate jumps from 0 to 1 mm at k = 1 (new sample)
        out.append(b(k * dt, np.array([1e-3]), 2))
    out = np.array(out)[:, 0]
    assert out[1] == pytest.approx(0.0, abs=1e-12)          # the jump is not applied at once
    assert np.all(np.diff(out[1:22]) == pytest.approx(1e-3 / 20))   # ramps over 20 ms
    assert np.all(out[21:] == 1e-3)                         # then the estimate itself


def test_smooth_estimate_without_new_samples_is_unchanged():
    b = CommandBlender(0.05)
    t = np.arange(0, 0.1, 1e-3)
    est = 0.3 + 0.1 * t
    got = [b(ti, np.array([e]), 7)[0] for ti, e in zip(t, est)]
    assert np.allclose(got, est)


def test_resume_from_hold_blends_from_the_held_command():
    b = CommandBlender(0.02)
    b.hold(np.array([0.30]))
    first = b(1.0, np.array([0.31]), 5)
    assert first[0] == pytest.approx(0.30)
    assert b(1.02, np.array([0.31]), 5)[0] == pytest.approx(0.31)


@pytest.mark.parametrize("bad", [-0.01, float("nan"), float("inf")])
def test_bad_blend_is_rejected(bad):
    with pytest.raises(ValueError, match="blend"):
        CommandBlender(bad)


def test_zero_blend_passes_through():
    b = CommandBlender(0.0)
    assert b(0.0, np.array([1.0]), 1)[0] == 1.0
    assert b(0.001, np.array([2.0]), 2)[0] == 2.0
