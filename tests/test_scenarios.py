"""Tests of pmpc_edu.scenarios: the TOML files, the loader's validation and provenance."""

import dataclasses
import hashlib
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from pmpc_edu import scenarios
from pmpc_edu.params import EstimatorParams, MPCConfig, NoiseParams, USVParams
from pmpc_edu.reference import RampReference
from pmpc_edu.scenarios import Scenario, StateConstraint, available, load, table

DATA = Path(__file__).parent / "data" / "scenarios"
PACKAGED = Path(scenarios.__file__).parent
SHORT = DATA / "short.toml"
SHORT_CHANNEL = DATA / "short_channel.toml"
S2 = 1 / math.sqrt(2)


def _write(tmp_path, text, name="case.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _edit(base: Path, old: str, new: str) -> str:
    text = base.read_text(encoding="utf-8")
    assert old in text, f"fixture changed: {old!r} not in {base.name}"
    return text.replace(old, new, 1)


def _line(base: Path, key: str) -> str:
    """The full line of ``key = {...}`` in a fixture file."""
    text = base.read_text(encoding="utf-8")
    return re.search(rf"^{re.escape(key)} = .*$", text, re.M).group(0)


# --------------------------------------------------------------------------- packaged scenarios


def test_available_lists_packaged_files():
    names = available()
    assert {"paper", "channel"} <= set(names)
    assert names == sorted(p.stem for p in PACKAGED.glob("*.toml"))


def test_paper_values_follow_spec():
    pytest.importorskip("pmpc_edu.obstacles")
    sc = load("paper")
    assert sc.name == "paper"
    u = sc.usv
    # SPEC D17 placeholders
    assert (u.m, u.Izz, u.d_u, u.d_v, u.d_r, u.L_hull, u.W_hull) == (
        25.0, 3.75, 10.0, 40.0, 5.0, 1.2, 0.6,
    )  # fmt: skip
    assert u.d_vr == 0.0 and u.d_rv == 0.0
    m = sc.mpc
    assert (m.N, m.Ts, m.F_max, m.eps) == (15, 0.1, 30.0, 0.1)
    np.testing.assert_array_equal(m.Q, [10, 10, 5, 10, 30, 0.1])
    # calibrated values may change (docs/calibration.md): assert only that they are documented
    # placeholders, never that they have a particular value (SPEC D15)
    for key in ("mpc.R", "mpc.max_iter", "mpc.tol", "mpc.trust_region", "mpc.terminal_eps"):
        source, note = sc.provenance[key]
        assert source == "placeholder" and note
    # SPEC §8 / D9 noise, D8 measurement noise
    np.testing.assert_array_equal(sc.noise.d_mean, [-7.5] * 4)
    np.testing.assert_array_equal(sc.noise.W_d, 0.1 * np.eye(4))
    sig = [0.05, 0.05, math.radians(0.5), 0.01, 0.01, math.radians(0.2)]
    np.testing.assert_allclose(sc.noise.R_v, np.diag(np.square(sig)), rtol=1e-12)
    assert sc.estimator == EstimatorParams(tau_dob=0.5, q_floor=1e-6)
    # simulation and reference (SPEC D2)
    assert sc.T_sim == 70.0 and sc.n_steps == 700 and sc.plant_substeps == 4
    np.testing.assert_array_equal(sc.x0, [0, 0, math.pi / 4, 0, 0, 0])
    np.testing.assert_array_equal(sc.F0, np.zeros(4))
    assert sc.reference == RampReference((0, 0), (50, 50), math.sqrt(2))
    np.testing.assert_allclose(sc.reference(30.0), [30, 30, math.pi / 4, 0, 0, 0])
    assert sc.state_constraints == ()


def test_paper_obstacles_follow_d12():
    pytest.importorskip("pmpc_edu.obstacles")
    sc = load("paper")
    mov, stat = sc.obstacles
    assert mov.name == "moving" and stat.name == "stationary"
    np.testing.assert_array_equal(mov.position, [18, 6])
    np.testing.assert_array_equal(mov.velocity, [-0.5, 0.5])
    assert mov.radius == 1.0
    assert sc.provenance["obstacles.moving.rho"][0] == "placeholder"
    np.testing.assert_array_equal(stat.position, [27.5, 26.5])
    np.testing.assert_array_equal(stat.velocity, [0, 0])
    assert stat.radius == 2.0
    assert sc.provenance["obstacles.stationary.rho"][0] == "placeholder"
    assert mov.gain < stat.gain  # the only FOUND-text fact about the gains
    # the moving obstacle crosses the path x = y at t = 12 s, at (12, 12)
    np.testing.assert_allclose(mov.position + 12.0 * mov.velocity, [12.0, 12.0])


def test_paper_provenance():
    pytest.importorskip("pmpc_edu.obstacles")
    sc = load("paper")
    prov = sc.provenance
    assert prov["noise.d_mean"][0] == "paper"
    assert prov["usv.m"][0] == "placeholder"
    paper = {k for k, (src, _) in prov.items() if src == "paper"}
    assert paper == {
        "noise.d_mean", "noise.W_d_diag", "mpc.Ts", "mpc.eps", "simulation.T_sim",
        "reference.start", "reference.end",
    }  # fmt: skip
    assert prov["reference.speed"][0] == "placeholder"  # ramp timing: SPEC D2
    assert prov["obstacles.stationary.gain"][0] == "placeholder"
    assert all(src in ("paper", "placeholder") for src, _ in prov.values())
    assert all(note.strip() for src, note in prov.values() if src == "placeholder")
    assert set(prov) == set(sc.values)


@pytest.mark.parametrize("name", ["paper", "channel"])
def test_sha256_and_path_match_the_file(name):
    pytest.importorskip("pmpc_edu.obstacles")
    sc = load(name)
    raw = (PACKAGED / f"{name}.toml").read_bytes()
    assert sc.sha256 == hashlib.sha256(raw).hexdigest()
    assert Path(sc.path).read_bytes() == raw


def _paper_like(sc):
    return (sc.usv, sc.estimator, sc.mpc.N, sc.T_sim, sc.reference)


def test_channel_shares_paper_values_and_has_no_obstacles():
    pytest.importorskip("pmpc_edu.obstacles")
    ch, pa = load("channel"), load("paper")
    assert ch.obstacles == ()
    assert _paper_like(ch) == _paper_like(pa)
    np.testing.assert_array_equal(ch.noise.d_mean, pa.noise.d_mean)
    # the controller weights are the channel's own placeholders (faster lateral response)
    assert ch.provenance["mpc.Q"][0] == "placeholder" and ch.provenance["mpc.R"][0] == "placeholder"
    for key, (src, _) in pa.provenance.items():
        if src == "paper":
            assert ch.provenance[key][0] == "paper" and ch.values[key] == pa.values[key]
    chan_keys = [k for k in ch.provenance if k.startswith("channel.")]
    assert chan_keys and all(ch.provenance[k][0] == "placeholder" for k in chan_keys)


@pytest.mark.parametrize("source", ["channel", SHORT_CHANNEL])
def test_channel_rows_put_the_reference_outside_starboard_bound(source):
    sc = load(source)
    stb, port = sc.state_constraints
    assert (stb.name, port.name) == ("cross_track_starboard", "cross_track_port")
    n_s = np.array([-S2, S2])  # starboard of the 45 degree path (south-east)
    np.testing.assert_allclose(stb.h, np.r_[n_s, 0, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(port.h, -stb.h)
    # centreline = reference line shifted 2 m to port; cross-track bounds +-1.5 m
    c0 = np.asarray(sc.values["channel.centre_start"])
    np.testing.assert_allclose(c0, -2.0 * n_s, atol=1e-15)
    X = sc.reference(np.linspace(0.0, 70.0, 29))
    cross = (X[:, :2] - c0) @ n_s  # independent cross-track of the reference to the centreline
    np.testing.assert_allclose(cross, 2.0, atol=1e-12)
    np.testing.assert_allclose(stb.value(X) - stb.upper, 0.5, atol=1e-12)  # outside by 0.5 m
    np.testing.assert_allclose(port.value(X) - port.upper, -3.5, atol=1e-12)  # inside
    # the vessel starts inside the channel
    assert stb.value(sc.x0) < stb.upper and port.value(sc.x0) < port.upper


def test_channel_heading_form_equals_direction_form(tmp_path):
    text = _edit(
        SHORT_CHANNEL,
        _line(SHORT_CHANNEL, "direction"),
        f'heading = {{ value = {math.pi / 4!r}, source = "placeholder", note = "45 deg" }}',
    )
    a, b = load(SHORT_CHANNEL), load(_write(tmp_path, text))
    for ra, rb in zip(a.state_constraints, b.state_constraints, strict=True):
        np.testing.assert_allclose(ra.h, rb.h, atol=1e-15)
        assert ra.upper == pytest.approx(rb.upper, abs=1e-12)


def test_full_covariance_matrices_are_accepted(tmp_path):
    text = _edit(
        SHORT_CHANNEL,
        _line(SHORT_CHANNEL, "W_d_diag"),
        "W_d = { value = [[0.1, 0.02, 0, 0], [0.02, 0.1, 0, 0], [0, 0, 0.1, 0], [0, 0, 0, 0.1]],"
        ' source = "placeholder", note = "correlated test case" }',
    )
    sc = load(_write(tmp_path, text))
    assert sc.noise.W_d[0, 1] == 0.02 and sc.noise.W_d[3, 3] == 0.1
    assert sc.provenance["noise.W_d"] == ("placeholder", "correlated test case")


def test_fixtures_load_and_are_short():
    sc = load(SHORT_CHANNEL)
    assert (sc.name, sc.T_sim, sc.n_steps, sc.mpc.N) == ("short_channel", 6.0, 60, 10)
    pytest.importorskip("pmpc_edu.obstacles")
    sc = load(str(SHORT))
    assert (sc.name, sc.n_steps, sc.mpc.N) == ("short", 60, 10)
    (obs,) = sc.obstacles
    assert obs.name == "static" and np.all(obs.velocity == 0)
    # slightly off the path: closer than r_o + r_A + rho, but not on the line
    d = abs(sc.reference.cross_track(obs.position))
    assert 0.1 < d < obs.radius + sc.usv.r_A + obs.rho


def test_load_accepts_path_objects_and_relative_strings(monkeypatch):
    monkeypatch.chdir(DATA)
    a = load("short_channel.toml")  # ends in .toml: a path, not a packaged name
    b = load(SHORT_CHANNEL)
    assert a == b and a.sha256 == b.sha256
    assert Path(a.path) == SHORT_CHANNEL.resolve()


# ------------------------------------------------------------------------ Scenario object


def test_to_dict_is_json_serialisable():
    sc = load(SHORT_CHANNEL)
    d = json.loads(json.dumps(sc.to_dict()))
    assert d["name"] == "short_channel" and d["sha256"] == sc.sha256
    assert d["mpc"]["Q"] == sc.mpc.Q.tolist() and d["n_steps"] == 60
    assert d["noise"]["W_d"] == (0.1 * np.eye(4)).tolist()
    assert d["provenance"]["noise.d_mean"] == ["paper", sc.provenance["noise.d_mean"][1]]
    assert d["state_constraints"][0]["name"] == "cross_track_starboard"
    assert d["reference"] == {"start": [0.0, 0.0], "end": [50.0, 50.0], "speed": math.sqrt(2)}
    assert d["modified"] == []


def test_replace_records_changes_and_validates():
    sc = load(SHORT_CHANNEL)
    sc2 = sc.replace(mpc=dataclasses.replace(sc.mpc, N=20), T_sim=3.0)
    assert sc2.mpc.N == 20 and sc2.n_steps == 30 and sc.mpc.N == 10
    assert set(sc2.modified) == {"mpc", "T_sim"} and sc.modified == ()
    assert sc2 != sc and sc.replace() == sc
    assert "modified after loading" in table(sc2)
    with pytest.raises(ValueError, match="T_sim"):
        sc.replace(T_sim=0.25)  # 2.5 steps of Ts = 0.1
    with pytest.raises(ValueError, match="plant_substeps"):
        sc.replace(plant_substeps=0)
    with pytest.raises(ValueError, match="x0"):
        sc.replace(x0=np.zeros(5))
    with pytest.raises(ValueError, match="usv"):
        sc.replace(usv=None)


def test_state_constraint_validation_and_value():
    c = StateConstraint("row", [1, 0, 0, 0, 0, 0], 2.0)
    assert c.value([3, 0, 0, 0, 0, 0]) == 3.0
    np.testing.assert_allclose(c.value(np.ones((4, 6))), np.ones(4))
    assert c == StateConstraint("row", np.array([1.0, 0, 0, 0, 0, 0]), 2)
    with pytest.raises(ValueError, match="h"):
        StateConstraint("row", np.zeros(6), 1.0)
    with pytest.raises(ValueError, match="h"):
        StateConstraint("row", np.ones(5), 1.0)
    with pytest.raises(ValueError, match="upper"):
        StateConstraint("row", np.ones(6), math.nan)
    with pytest.raises(ValueError, match="name"):
        StateConstraint("", np.ones(6), 1.0)


def test_scenario_holds_the_params_types():
    sc = load(SHORT_CHANNEL)
    assert isinstance(sc, Scenario)
    assert isinstance(sc.usv, USVParams) and isinstance(sc.noise, NoiseParams)
    assert isinstance(sc.mpc, MPCConfig) and isinstance(sc.reference, RampReference)
    assert not sc.x0.flags.writeable and not sc.F0.flags.writeable


def test_table_has_one_row_per_value():
    sc = load(SHORT_CHANNEL)
    text = table(sc)
    lines = text.splitlines()
    for key, (src, note) in sc.provenance.items():
        (row,) = [ln for ln in lines if ln.split() and ln.split()[0] == key]
        assert src in row and note in row
    assert re.search(r"^usv\.m\s+25\s+kg\s+placeholder", text, re.M)
    assert re.search(r"^mpc\.Ts\s+0\.1\s+s\s+paper", text, re.M)
    assert "cross_track_starboard" in text and sc.sha256[:12] in text


# ------------------------------------------------------------------------ malformed input

U = _line(SHORT_CHANNEL, "m")  # m = { value = 25.0, source = "placeholder", note = ... }


def _m(**entry):
    parts = ", ".join(f"{k} = {v}" for k, v in entry.items())
    return "m = { " + parts + " }"


NOTE = '"why"'
MALFORMED = [
    # (description, old line, new text, key the message must name)
    ("missing key", _line(SHORT_CHANNEL, "d_u"), "", "usv.d_u"),
    ("unknown key", U, U + '\nmass = { value = 1.0, source = "paper" }', "usv.mass"),
    ("unknown inner key", U, _m(value=25, source='"paper"', unit='"kg"'), "usv.m.unit"),
    ("bare number", U, "m = 25.0", "usv.m"),
    ("string number", U, _m(value='"25"', source='"placeholder"', note=NOTE), "usv.m"),
    ("bool number", U, _m(value="true", source='"placeholder"', note=NOTE), "usv.m"),
    ("negative mass", U, _m(value=-1.0, source='"placeholder"', note=NOTE), "usv.m"),
    ("zero mass", U, _m(value=0, source='"placeholder"', note=NOTE), "usv.m"),
    ("nan", U, _m(value="nan", source='"placeholder"', note=NOTE), "usv.m"),
    ("inf", U, _m(value="inf", source='"placeholder"', note=NOTE), "usv.m"),
    ("missing value", U, _m(source='"paper"'), "usv.m.value"),
    ("missing source", U, _m(value=25.0, note=NOTE), "usv.m.source"),
    ("bad source", U, _m(value=25.0, source='"guess"', note=NOTE), "usv.m.source"),
    ("missing note", U, _m(value=25.0, source='"placeholder"'), "usv.m.note"),
    ("empty note", U, _m(value=25.0, source='"placeholder"', note='" "'), "usv.m.note"),
    ("note not string", U, _m(value=25.0, source='"paper"', note=3), "usv.m.note"),
]
for eps in ("0.0", "1.0", "1.5", "-0.1"):
    MALFORMED.append(
        (f"eps {eps}", _line(SHORT_CHANNEL, "eps"),
         f'eps = {{ value = {eps}, source = "paper", note = "x" }}', "mpc.eps")
    )  # fmt: skip
MALFORMED += [
    ("short Q", _line(SHORT_CHANNEL, "Q"),
     'Q = { value = [1, 1, 1, 1, 1], source = "placeholder", note = "x" }', "mpc.Q"),
    ("Q not a list", _line(SHORT_CHANNEL, "Q"),
     'Q = { value = 1.0, source = "placeholder", note = "x" }', "mpc.Q"),
    ("inf in Q", _line(SHORT_CHANNEL, "Q"),
     'Q = { value = [inf, 1, 1, 1, 1, 1], source = "placeholder", note = "x" }', "mpc.Q[0]"),
    ("negative Q", _line(SHORT_CHANNEL, "Q"),
     'Q = { value = [-1, 1, 1, 1, 1, 1], source = "placeholder", note = "x" }', "mpc.Q"),
    ("float N", _line(SHORT_CHANNEL, "N"),
     'N = { value = 10.0, source = "placeholder", note = "x" }', "mpc.N"),
    ("zero N", _line(SHORT_CHANNEL, "N"),
     'N = { value = 0, source = "placeholder", note = "x" }', "mpc.N"),
    ("long F0", _line(SHORT_CHANNEL, "F0"),
     'F0 = { value = [0, 0, 0, 0, 0], source = "placeholder", note = "x" }', "simulation.F0"),
    ("R_v negative", _line(SHORT_CHANNEL, "R_v_diag"),
     'R_v_diag = { value = [1, 1, -1, 1, 1, 1], source = "placeholder", note = "x" }',
     "noise.R_v_diag"),
    ("both W_d forms", _line(SHORT_CHANNEL, "W_d_diag"),
     _line(SHORT_CHANNEL, "W_d_diag") + '\nW_d = { value = [[1, 0, 0, 0], [0, 1, 0, 0], '
     '[0, 0, 1, 0], [0, 0, 0, 1]], source = "placeholder", note = "x" }', "noise.W_d"),
    ("asymmetric W_d", _line(SHORT_CHANNEL, "W_d_diag"),
     'W_d = { value = [[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], '
     'source = "placeholder", note = "x" }', "noise.W_d"),
    ("ragged W_d", _line(SHORT_CHANNEL, "W_d_diag"),
     'W_d = { value = [[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]], '
     'source = "placeholder", note = "x" }', "noise.W_d[1]"),
    ("T_sim not multiple", _line(SHORT_CHANNEL, "T_sim"),
     'T_sim = { value = 0.25, source = "placeholder", note = "x" }', "simulation.T_sim"),
    ("T_sim negative", _line(SHORT_CHANNEL, "T_sim"),
     'T_sim = { value = -6.0, source = "placeholder", note = "x" }', "simulation.T_sim"),
    ("substeps zero", _line(SHORT_CHANNEL, "plant_substeps"),
     'plant_substeps = { value = 0, source = "placeholder", note = "x" }',
     "simulation.plant_substeps"),
    ("end equals start", _line(SHORT_CHANNEL, "end"),
     'end = { value = [0.0, 0.0], source = "paper", note = "x" }', "reference.end"),
    ("zero speed", _line(SHORT_CHANNEL, "speed"),
     'speed = { value = 0.0, source = "placeholder", note = "x" }', "reference.speed"),
    ("negative tau", _line(SHORT_CHANNEL, "tau_dob"),
     'tau_dob = { value = -0.5, source = "placeholder", note = "x" }', "estimator.tau_dob"),
    ("missing section", "[estimator]", "[unused_estimator]", "unused_estimator"),
    ("meta name missing", 'name = "short_channel"', "", "meta.name"),
    ("meta name not string", 'name = "short_channel"', "name = 3", "meta.name"),
    ("meta extra key", 'name = "short_channel"', 'name = "x"\nauthor = "me"', "meta.author"),
    ("channel width", _line(SHORT_CHANNEL, "half_width"),
     'half_width = { value = 0.0, source = "placeholder", note = "x" }', "channel.half_width"),
    ("channel both forms", _line(SHORT_CHANNEL, "direction"),
     _line(SHORT_CHANNEL, "direction") + '\nheading = { value = 0.5, source = "placeholder", '
     'note = "x" }', "channel.heading"),
    ("channel zero direction", _line(SHORT_CHANNEL, "direction"),
     'direction = { value = [0, 0], source = "placeholder", note = "x" }', "channel.direction"),
    ("channel row names", _line(SHORT_CHANNEL, "row_names"), 'row_names = ["a"]',
     "channel.row_names"),
    ("channel unknown key", _line(SHORT_CHANNEL, "half_width"),
     _line(SHORT_CHANNEL, "half_width") + '\nwidth = { value = 3.0, source = "paper" }',
     "channel.width"),
    ("bad TOML", U, "m = { value = 25.0, source = ", "TOML"),
]  # fmt: skip


@pytest.mark.parametrize(
    "old, new, key", [case[1:] for case in MALFORMED], ids=[case[0] for case in MALFORMED]
)
def test_malformed_file_raises_naming_the_key(tmp_path, old, new, key):
    path = _write(tmp_path, _edit(SHORT_CHANNEL, old, new))
    with pytest.raises(ValueError) as info:
        load(path)
    msg = str(info.value)
    assert key in msg, msg
    if key != "TOML":
        assert msg.startswith(key.split("[")[0]), msg  # the key leads the message


def test_missing_section_is_named(tmp_path):
    text = SHORT_CHANNEL.read_text(encoding="utf-8")
    start = text.index("[estimator]")
    end = text.index("[mpc]")
    with pytest.raises(ValueError, match=r"^estimator: missing section"):
        load(_write(tmp_path, text[:start] + text[end:]))


def test_key_in_the_wrong_section_is_unknown(tmp_path):
    text = _edit(SHORT_CHANNEL, "[noise]\n", "[noise]\n" + U + "\n")
    with pytest.raises(ValueError, match=r"^noise\.m: unknown key"):
        load(_write(tmp_path, text))


def test_eps_message_gives_the_range(tmp_path):
    line = _line(SHORT_CHANNEL, "eps")
    text = _edit(SHORT_CHANNEL, line, 'eps = { value = 1.0, source = "paper" }')
    with pytest.raises(ValueError, match=r"^mpc\.eps: .*\(0, 1\)"):
        load(_write(tmp_path, text))


def test_negative_mass_message(tmp_path):
    text = _edit(SHORT_CHANNEL, U, _m(value=-2, source='"placeholder"', note=NOTE))
    with pytest.raises(ValueError, match=r"^usv\.m: must be > 0"):
        load(_write(tmp_path, text))


def test_vector_length_message(tmp_path):
    line = _line(SHORT_CHANNEL, "Q")
    text = _edit(SHORT_CHANNEL, line, 'Q = { value = [1, 1, 1, 1, 1], source = "paper" }')
    with pytest.raises(ValueError, match=r"^mpc\.Q: expected 6 values, got 5$"):
        load(_write(tmp_path, text))


def test_unknown_scenario_name_lists_available():
    with pytest.raises(ValueError, match="unknown scenario 'nope'") as info:
        load("nope")
    assert all(name in str(info.value) for name in available())


def test_non_path_argument_raises_value_error():
    with pytest.raises(ValueError, match="name_or_path"):
        load(3)


def test_missing_file_raises_value_error(tmp_path):
    with pytest.raises(ValueError, match="missing.toml"):
        load(tmp_path / "missing.toml")


def test_not_utf8_raises_value_error(tmp_path):
    path = tmp_path / "bin.toml"
    path.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ValueError, match="TOML"):
        load(path)


@pytest.mark.parametrize(
    "old, new, key",
    [
        ("position = { value = [4.0, 3.2]", "position = { value = [4]", "obstacles.static.pos"),
        ("radius = { value = 0.5", "radius = { value = -0.5", "obstacles.static.radius"),
        ("gain = { value = 20.0", "gain = { value = -1.0", "obstacles.static.gain"),
        ("rho = { value = 0.5", "rho = { value = nan", "obstacles.static.rho"),
        ('name = "static"', "", "obstacles[0].name"),
        ('name = "static"', 'name = "a.b"', "obstacles[0].name"),
        ("radius = { value = 0.5", "size = 1\nradius = { value = 0.5", "obstacles.static.size"),
    ],
)
def test_malformed_obstacle_raises_naming_the_key(tmp_path, old, new, key):
    pytest.importorskip("pmpc_edu.obstacles")
    with pytest.raises(ValueError) as info:
        load(_write(tmp_path, _edit(SHORT, old, new)))
    assert str(info.value).startswith(key), str(info.value)


def test_duplicate_obstacle_names(tmp_path):
    pytest.importorskip("pmpc_edu.obstacles")
    text = SHORT.read_text(encoding="utf-8")
    block = text[text.index("[[obstacles]]") :]
    with pytest.raises(ValueError, match=r"^obstacles\[1\]\.name: duplicate"):
        load(_write(tmp_path, text + "\n" + block))


def test_obstacles_must_be_an_array_of_tables(tmp_path):
    text = "obstacles = 3\n" + SHORT_CHANNEL.read_text(encoding="utf-8")
    with pytest.raises(ValueError, match=r"^obstacles: expected an array of tables"):
        load(_write(tmp_path, text))
