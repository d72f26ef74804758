"""Scenario loading and every validation error (file and key named)."""

import re

import pytest

from master.scenario import Scenario, available_scenarios, load_scenario

BASE = """
name = "t"
duration = 2.0
[operator]
start = [0.0, 0.0, 0.0, 0.0]
waypoints = [{ pos = [0.01, 0.0, 0.0, 0.0], move = 0.5, hold = 0.1 }]
"""


def test_lee2010_contents():
    sc = load_scenario("lee2010")
    assert isinstance(sc, Scenario)
    assert sc.name == "lee2010" and sc.scene == "lee2010" and sc.network == "lee2010"
    assert sc.duration == 5.0 and sc.motion_rate == 50.0 and sc.force_rate == 1000.0
    assert sc.seed == 0
    assert sc.map.scale == 1.0 and sc.map.offset == (0.30, 0.00, 0.05, 0.0)
    assert sc.operator.start == (-0.02, 0.0, 0.0, 0.0)
    assert sc.operator.repeat
    assert sc.waypoints[0].pos == (0.05, 0.0, 0.0, 0.0)
    assert any(w.pos[1] == 0.05 for w in sc.waypoints)
    assert sc.tremor.enabled and sc.tremor.band == (8.0, 12.0)
    assert 5e-5 <= sc.tremor.rms[0] <= sc.tremor.rms[1] <= 2e-4
    assert sc.noise_motion.enabled and sc.noise_force.enabled
    assert sc.noise["motion"].law == "gamma" and sc.noise_motion.shape == 2.0
    assert sc.noise_motion.scale == pytest.approx(1 / 3 * 1e-3, rel=1e-4) and sc.noise_force.scale == pytest.approx(1 / 3, rel=1e-4)
    assert sc.noise_force.std == pytest.approx(2 ** 0.5 / 3, rel=1e-4)
    assert not sc.operator.hand.enabled
    with pytest.raises(Exception):
        sc.duration = 3.0   # frozen


def test_names_and_paths():
    assert {"lee2010", "free"} <= set(available_scenarios())
    free = load_scenario("free")
    assert not free.noise_motion.enabled and free.noise_motion.std == 0.0
    assert load_scenario(free.path) == free
    with pytest.raises(ValueError, match="unknown scenario 'nope'.*lee2010"):
        load_scenario("nope")


def _load(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return load_scenario(p), p


def test_minimal_file_defaults(tmp_path):
    sc, p = _load(tmp_path, BASE)
    assert sc.path == str(p)
    assert sc.motion_rate == 50.0 and sc.force_rate == 1000.0 and sc.scene == "lee2010"
    assert not sc.noise_motion.enabled and sc.noise_motion.scale == pytest.approx(1 / 3 * 1e-3)
    assert sc.tremor.rms == (1e-4, 1e-4)


def test_gaussian_noise_and_scalar_rms(tmp_path):
    sc, _ = _load(tmp_path, BASE + """
[operator.tremor]
rms = 1.2e-4
[noise.motion]
enabled = true
law = "gaussian"
sigma = 2e-5
""")
    assert sc.tremor.rms == (1.2e-4, 1.2e-4)
    assert sc.noise_motion.law == "gaussian" and sc.noise_motion.std == 2e-5


def test_trace_scenario(tmp_path):
    (tmp_path / "tr.csv").write_text("time,x,y,z,roll\n0,0,0,0,0\n1,0.01,0,0,0\n")
    sc, _ = _load(tmp_path, 'name = "tr"\n[operator]\ntrace = "tr.csv"\n')
    assert sc.operator.trace == str((tmp_path / "tr.csv").resolve())
    from master.operator import Operator
    op = Operator.from_scenario(sc)
    assert op.intended(0.5)[0] == pytest.approx(0.005)


# (file text, key named in the message, words in the message)
BAD = [
    ("colour = 1\n" + BASE, "colour", "unknown key"),
    (BASE + "colour = 1\n", "operator.colour", "unknown key"),
    (BASE.replace('name = "t"', 'name = 3'), "name", "non-empty string"),
    (BASE.replace('name = "t"\n', ""), "name", "required"),
    (BASE.replace("duration = 2.0", "duration = -1.0"), "duration", r"\(0.0, 3600.0\]"),
    (BASE.replace("duration = 2.0", 'duration = "5"'), "duration", "must be a number"),
    (BASE.replace("duration = 2.0", "duration = true"), "duration", "must be a number"),
    (BASE.replace("duration = 2.0", "duration = nan"), "duration", "finite"),
    (BASE + "[rates]\nmotion_hz = 0\n", "rates.motion_hz", "must be in"),
    (BASE + "[rates]\nforce_hz = -1000\n", "rates.force_hz", "must be in"),
    (BASE + "[rates]\nmotion = 50\n", "rates.motion", "unknown key"),
    ("seed = 1.5\n" + BASE, "seed", "integer"),
    ("seed = -1\n" + BASE, "seed", "must be in"),
    ('scene = ""\n' + BASE, "scene", "non-empty string"),
    (BASE.replace("move = 0.5", "move = -0.5"), "operator.waypoints[0].move", "segment duration"),
    (BASE.replace("move = 0.5", "move = 0"), "operator.waypoints[0].move", "must be in"),
    (BASE.replace("hold = 0.1", "hold = -0.1"), "operator.waypoints[0].hold", "must be in"),
    (BASE.replace(", hold = 0.1", ", speed = 1"), "operator.waypoints[0].speed", "unknown key"),
    (BASE.replace("move = 0.5, ", ""), "operator.waypoints[0].move", "required"),
    (BASE.replace("[0.01, 0.0, 0.0, 0.0]", "[0.06, 0.0, 0.0, 0.0]"), r"operator.waypoints[0].pos[0]",
     "outside the device workspace"),
    (BASE.replace("[0.01, 0.0, 0.0, 0.0]", "[10.0, 0.0, 0.0, 0.0]"), r"operator.waypoints[0].pos[0]",
     "outside the device workspace"),
    (BASE.replace("[0.01, 0.0, 0.0, 0.0]", "[0.0, 0.0, -0.051, 0.0]"), r"operator.waypoints[0].pos[2]",
     "outside the device workspace"),
    (BASE.replace("[0.01, 0.0, 0.0, 0.0]", "[0.0, 0.0, 0.0]"), r"operator.waypoints[0].pos",
     "list of 4 numbers"),
    (BASE.replace("[0.01, 0.0, 0.0, 0.0]", "[0.0, 0.0, 0.0, 4.0]"), r"operator.waypoints[0].pos[3]",
     "roll"),
    (BASE.replace("start = [0.0, 0.0, 0.0, 0.0]", "start = [0.0, 0.2, 0.0, 0.0]"), "operator.start[1]",
     "outside the device workspace"),
    (BASE.replace("waypoints = [", "waypoints = []\nx = ["), "operator.x", "unknown key"),
    (BASE.replace('waypoints = [{ pos = [0.01, 0.0, 0.0, 0.0], move = 0.5, hold = 0.1 }]',
                  "waypoints = []"), "operator.waypoints", "at least one waypoint"),
    (BASE.replace("waypoints = [{", "waypoints = [3, {"), "operator.waypoints[0]", "must be a table"),
    (BASE + "[operator.tremor]\nrms = -1e-4\n", "operator.tremor.rms", "must be in"),
    (BASE + "[operator.tremor]\nrms = [2e-4, 1e-4]\n", "operator.tremor.rms", "must not exceed"),
    (BASE + "[operator.tremor]\nband = [12.0, 8.0]\n", "operator.tremor.band", "below"),
    (BASE + "[operator.tremor]\ncomponents = 0\n", "operator.tremor.components", "must be in"),
    (BASE + "[operator.tremor]\nenabled = 1\n", "operator.tremor.enabled", "true or false"),
    (BASE + "[operator.hand]\nmass = 0\n", "operator.hand.mass", "must be in"),
    (BASE + "[operator.hand]\nstiffness = -400\n", "operator.hand.stiffness", "must be in"),
    (BASE + "[map]\nscale = 0\n", "map.scale", "must be in"),
    (BASE + "[map]\noffset = [0.3, 0.0, 0.05]\n", "map.offset", "list of 4"),
    (BASE + "[noise.motion]\nlaw = \"cauchy\"\n", "noise.motion.law", "'gamma', 'gaussian'"),
    (BASE + "[noise.motion]\nshape = 0\n", "noise.motion.shape", "must be in"),
    (BASE + "[noise.force]\nscale = -3e-3\n", "noise.force.scale", "must be in"),
    (BASE + "[noise.force]\nlaw = \"gaussian\"\nsigma = -1\n", "noise.force.sigma", "must be in"),
    (BASE + "[noise.force]\nlaw = \"gaussian\"\nshape = 2\n", "noise.force.shape", "unknown key"),
    (BASE + "[noise.torque]\nenabled = true\n", "noise.torque", "unknown key"),
    (BASE + "[noise]\nmotion = 3\n", "noise.motion", "must be a table"),
    (BASE.replace("[operator]", '[operator]\ntrace = "x.csv"'), "operator.trace", "not both"),
    ('name = "t"\n[operator]\ntrace = "missing.csv"\n', "operator.trace", "cannot open trace"),
]


@pytest.mark.parametrize("text, key, words", BAD, ids=[f"{i}-{b[1]}" for i, b in enumerate(BAD)])
def test_validation_errors_name_file_and_key(tmp_path, text, key, words):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ValueError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert str(p) in msg
    assert f"'{key}'" in msg, msg
    assert re.search(words, msg), msg


def test_bad_trace_csv_named_through_scenario(tmp_path):
    (tmp_path / "mm.csv").write_text("time,x,y,z,roll\n0,0,0,0,0\n1,20,0,0,0\n")
    p = tmp_path / "s.toml"
    p.write_text('name = "t"\n[operator]\ntrace = "mm.csv"\n')
    with pytest.raises(ValueError, match=r"operator.trace.*mm.csv: line 3: x = 20.0.*not mm"):
        load_scenario(p)


def test_invalid_toml_and_unreadable(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("name = \n")
    with pytest.raises(ValueError, match="broken.toml: invalid TOML"):
        load_scenario(p)
    with pytest.raises(ValueError, match="cannot read scenario file"):
        load_scenario(tmp_path / "absent.toml")
    q = tmp_path / "bin.toml"
    q.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ValueError, match="not UTF-8"):
        load_scenario(q)


def test_noise_spec_makes_predict_noise():
    pytest.importorskip("predict.models")
    import numpy as np
    sc = load_scenario("lee2010")
    for spec in (sc.noise_motion, sc.noise_force):
        x = spec.make().sample(np.random.default_rng(0), 100_000)
        assert abs(x.mean()) < 0.02 * spec.std          # centred
        assert x.std() == pytest.approx(spec.std, rel=0.02)
    assert load_scenario("free").noise_motion.make() is None
