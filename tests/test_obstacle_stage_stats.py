"""The chance constraint tested as posed at every stage j of the plan (eq-obstacle-violation-stage):
the realised position at step k + j beyond the stage-j row about the true obstacle, given that the
stage-j row binds; per-stage records and counts, the Monte Carlo family and the study script."""

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import stats
from support import load_file

from pmpc_edu import metrics, montecarlo
from pmpc_edu.mpc.formulation import Formulation
from pmpc_edu.mpc.sqp import SQPController
from pmpc_edu.obstacles import Obstacle
from pmpc_edu.params import ObstacleNoise
from pmpc_edu.scenarios import load
from pmpc_edu.simulate import simulate

ROOT = Path(__file__).resolve().parents[1]
R_O = 1.5  # r_A + r_o + rho of the stand-in scenario


def _scenario(velocity=(0.0, 0.0), position=(0.0, 0.0)):
    """A scenario stand-in with one constant-velocity obstacle (R_o = 1.5)."""
    ob = Obstacle("o", position, velocity=velocity, radius=0.5, rho=R_O - 1.0)
    return SimpleNamespace(obstacles=(ob,), usv=SimpleNamespace(r_A=0.5))


def _result(x_pos, normal, centre, slack_or_offset, margin, sigma, has, Ts=0.1, offset=False):
    """A result-like object for one obstacle, rows of shape (n, 1, N): the nominal bound is
    R_o + n'c_hat; ``slack_or_offset`` is the slack (or, with ``offset``, the plan's offset
    n'(p_bar - c_hat), from which the slack follows)."""
    n, N = has.shape
    bound = R_O + np.sum(normal * centre, axis=-1)
    slack = (slack_or_offset - R_O - margin) if offset else slack_or_offset
    x = np.zeros((n + 1, 6))
    x[:, :2] = x_pos
    return SimpleNamespace(
        t=Ts * np.arange(n + 1), x=x, meta={"obstacle_rows": "position"},
        obs_has_row=has[:, None], obs_normal=normal[:, None], obs_bound=bound[:, None],
        obs_margin=np.broadcast_to(margin, (n, N))[:, None].copy(),
        obs_slack=np.asarray(slack, float)[:, None],
        obs_binding=(np.abs(slack) <= 1e-4)[:, None], obs_centre=centre[:, None],
        obs_sigma=np.broadcast_to(sigma, (n, N))[:, None].copy())


def _hand_made():
    """Four steps, two stages, an obstacle at rest at the origin, normal (0, 1), margin 0.2,
    sd 0.1: the plan's offset is slack + 1.7."""
    x_pos = np.array([[0, 0], [0, 1.45], [1.2, 1.6], [0.9, 1.45], [0, 1.4]], float)
    slack = np.array([[0.0, 0.5],     # k=0: j=1 binds -> x1 (beyond, inside); j=2 -> x2 clear
                      [0.0, 0.0],     # k=1: j=1 binds -> x2 clear; j=2 binds -> x3 beyond, outside
                      [0.0, -0.3],    # k=2: no stage-1 row; j=2 infeasible -> x4 beyond, inside
                      [0.0, 0.0]])    # k=3: j=1 binds -> x4 beyond, inside; j=2: no x5
    has = np.array([[True, True], [True, True], [False, True], [True, True]])
    normal = np.zeros((4, 2, 2))
    normal[..., 1] = 1.0
    return _result(x_pos, normal, np.zeros((4, 2, 2)), slack, 0.2, 0.1, has)


def test_stage_records_on_hand_made_steps():
    rec = metrics.obstacle_stage_records(_hand_made(), _scenario())
    assert rec["kind"] == "position" and rec["binding"].shape == (4, 1, 2)
    T, F = True, False
    np.testing.assert_array_equal(rec["trial"][:, 0], [[T, T], [T, T], [F, T], [T, F]])
    np.testing.assert_array_equal(rec["binding"][:, 0], [[T, F], [T, T], [F, F], [T, F]])
    np.testing.assert_array_equal(rec["infeasible"][:, 0], [[F, F], [F, F], [F, T], [F, F]])
    np.testing.assert_array_equal(rec["row_violated"][:, 0], [[T, F], [F, T], [F, T], [T, F]])
    np.testing.assert_array_equal(rec["intrusion"][:, 0], [[T, F], [F, F], [F, T], [T, F]])
    # z = (realised offset - planned offset) / 0.1, planned = slack + 1.7
    want = np.array([[-2.5, -6.0], [-1.0, -2.5], [np.nan, 0.0], [-3.0, np.nan]])
    np.testing.assert_allclose(rec["z"][:, 0], want)
    np.testing.assert_allclose(rec["p_model"][:, 0],
                               stats.norm.cdf([[-2, -7], [-2, -2], [np.nan, 1], [-2, np.nan]]))


def test_stage_counts_exact_and_burn_in():
    c = metrics.obstacle_stage_counts(_hand_made(), _scenario())
    assert c["trials"] == [3, 3] and c["binding"] == [3, 1] and c["infeasible"] == [0, 1]
    assert c["binding_row_violations"] == [2, 1] and c["binding_intrusions"] == [2, 0]
    assert c["row_violations"] == [2, 2]
    np.testing.assert_allclose(c["binding_predicted"], [3 * stats.norm.cdf(-2),
                                                        stats.norm.cdf(-2)])
    assert c["bz_n"] == [3, 1] and c["z_n"] == [3, 3]
    np.testing.assert_allclose(c["bz_sum"], [-6.5, -2.5])
    np.testing.assert_allclose(c["bz_sumsq"], [2.5**2 + 1 + 9, 2.5**2])
    late = metrics.obstacle_stage_counts(_hand_made(), _scenario(), burn_in=0.1)  # k >= 1
    assert late["trials"] == [2, 2] and late["binding"] == [2, 1]
    assert late["binding_row_violations"] == [1, 1]
    with pytest.raises(ValueError, match="burn_in"):
        metrics.obstacle_stage_counts(_hand_made(), _scenario(), burn_in=-1.0)
    with pytest.raises(ValueError, match="tol"):
        metrics.obstacle_stage_records(_hand_made(), _scenario(), tol=0.0)
    with pytest.raises(ValueError, match="obstacle rows"):
        metrics.obstacle_stage_records(SimpleNamespace(obs_has_row=None), _scenario())


def test_stage_family_pools_over_stages_and_runs():
    rows = [{"obstacle_stages": metrics.obstacle_stage_counts(_hand_made(), _scenario())}] * 2
    fam = montecarlo.obstacle_stage_family(rows)
    assert fam["n"] == 8 and fam["violations"] == 6 and fam["rate"] == 0.75
    assert set(fam["per_stage"]) == {"1", "2"} and fam["stages_without_binding"] == []
    assert fam["per_stage"]["1"]["n"] == 6 and fam["per_stage"]["1"]["violations"] == 4
    assert fam["per_stage"]["2"]["rate"] == 1.0 and fam["intrusions"] == 4
    assert fam["binding_share"] == pytest.approx(8 / 12)
    assert fam["zscore"]["n"] == 8 and fam["zscore"]["mean"] == pytest.approx(-9.0 / 4)
    z_all = fam["zscore_all_per_stage"]
    assert [z["n"] for z in z_all] == [6, 6]
    assert z_all[0]["mean"] == pytest.approx(-6.5 / 3)
    assert z_all[1]["mean"] == pytest.approx(-8.5 / 3)
    # identical runs: the between-runs interval is degenerate, the pooled one is said to be used
    assert "Clopper-Pearson" in fam["method"]
    vel = {"obstacle_stages": dict(rows[0]["obstacle_stages"], kind="velocity")}
    assert montecarlo.obstacle_stage_family([vel]) == {}


@pytest.mark.parametrize("kappa_rule, eps", [("gaussian", 0.1), ("gaussian", 0.2),
                                             ("cantelli", 0.2)])
def test_gaussian_plans_on_stage_rows_violate_at_phi_minus_kappa(kappa_rule, eps):
    """Independent check (no project helper builds the test data): an obstacle moving at
    constant velocity; at each step one stage j in {1, 2, 3} carries a row (the outcome steps
    k + j are all distinct), the tracker's centre and the vessel's position at k + j drawn from
    stage-j Gaussians that grow with j, the plan put on the tightened row. The rate beyond the
    row about the true centre given binding is Phi(-kappa), per stage and pooled, and the
    z-scores have sd 1."""
    rng = np.random.default_rng(11)
    n, N = 30000, 3
    kappa = stats.norm.ppf(1 - eps) if kappa_rule == "gaussian" else np.sqrt((1 - eps) / eps)
    p0, v = np.array([2.0, -1.0]), np.array([0.3, 0.2])
    k = np.arange(n)
    j = k % 3 + 1  # outcome steps k + j: residues 1, 0, 2 mod 3 for j = 1, 2, 3 -> distinct
    k, j = k[k + j <= n], j[k + j <= n]  # the outcome inside the run
    out = k + j
    assert np.unique(out).size == k.size
    has = np.zeros((n, N), bool)
    has[k, j - 1] = True
    S_x = np.array([[0.02, 0.005], [0.005, 0.01]])
    S_o = np.array([[0.03, -0.01], [-0.01, 0.04]])
    S_xj = S_x[None] * j[:, None, None]  # the tube grows along the horizon
    S_oj = S_o[None] * (1 + 0.5 * j)[:, None, None]
    t = 0.1 * np.arange(n + 1)
    c_true = p0 + t[out][:, None] * v
    m = k.size
    c_hat = c_true + np.einsum("kij,kj->ki", np.linalg.cholesky(S_oj), rng.standard_normal((m, 2)))
    ang = rng.uniform(0, 2 * np.pi, m)
    nrm = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    sig = np.sqrt(np.einsum("ki,kij,kj->k", nrm, S_xj + S_oj, nrm))
    p_bar = c_hat + (R_O + kappa * sig)[:, None] * nrm  # on the tightened row
    p_real = p_bar + np.einsum("kij,kj->ki", np.linalg.cholesky(S_xj), rng.standard_normal((m, 2)))
    x_pos = np.zeros((n + 1, 2))
    x_pos[out] = p_real
    normal, centre = np.zeros((n, N, 2)), np.zeros((n, N, 2))
    offset, margin, sigma = np.zeros((n, N)), np.zeros((n, N)), np.ones((n, N))
    normal[k, j - 1], centre[k, j - 1] = nrm, c_hat
    offset[k, j - 1] = R_O + kappa * sig  # n'(p_bar - c_hat)
    margin[k, j - 1], sigma[k, j - 1] = kappa * sig, sig
    sc = _scenario(velocity=v, position=p0)

    def result(mask):
        return _result(x_pos, normal, centre, offset, margin, sigma, has & mask, offset=True)

    c = metrics.obstacle_stage_counts(result(True), sc)
    want = stats.norm.cdf(-kappa)
    assert c["binding"] == [int(np.sum(j == i)) for i in (1, 2, 3)] == c["trials"]
    for i in range(N):
        b = c["binding"][i]
        rate = c["binding_row_violations"][i] / b
        assert abs(rate - want) <= 4 * np.sqrt(want * (1 - want) / b) + 1 / b
        assert c["binding_predicted"][i] == pytest.approx(b * want, rel=1e-6)
        sd = np.sqrt(c["bz_sumsq"][i] / c["bz_n"][i] - (c["bz_sum"][i] / c["bz_n"][i]) ** 2)
        assert abs(sd - 1.0) < 0.04
        assert c["binding_intrusions"][i] <= c["binding_row_violations"][i]
    # ten "runs" (blocks of steps): the between-runs interval of the pooled rate covers it
    rows = [{"obstacle_stages": metrics.obstacle_stage_counts(
        result(np.isin(np.arange(n), part)[:, None]), sc)}
        for part in np.array_split(np.arange(n), 10)]
    fam = montecarlo.obstacle_stage_family(rows)
    assert fam["n"] == m and set(fam["per_stage"]) == {"1", "2", "3"}
    assert fam["ci95"][0] <= want <= fam["ci95"][1]
    assert abs(fam["rate"] - want) <= 4 * np.sqrt(want * (1 - want) / m)
    assert abs(fam["zscore"]["sd"] - 1.0) < 0.03


@pytest.fixture(scope="module")
def chance_loop():
    sc = load("encounters", "stationary").replace(obstacle_noise=ObstacleNoise(position_sd=0.1))
    return sc, simulate(sc, SQPController(sc, Formulation.paper(obstacles="chance")), seed=3,
                        T_sim=7.0, progress=False)


def test_stage_one_is_the_stage1_statistic(chance_loop):
    sc, res = chance_loop
    one = metrics.obstacle_stage1_records(res, sc)
    all_ = metrics.obstacle_stage_records(res, sc)
    for key in ("trial", "binding", "infeasible", "row_violated", "intrusion"):
        np.testing.assert_array_equal(all_[key][:, :, 0], one[key])
    np.testing.assert_allclose(all_["z"][:, :, 0], one["z"], atol=1e-9)
    np.testing.assert_allclose(all_["p_model"][:, :, 0], one["p_model"], atol=1e-12)
    # every stage: the controller's own binding flag, wherever the outcome is inside the run
    n, _, N = res.obs_has_row.shape
    inside = (np.arange(n)[:, None] + np.arange(1, N + 1)[None, :] <= n)[:, None, :]
    np.testing.assert_array_equal(all_["binding"], res.obs_binding & inside)
    c = metrics.obstacle_stage_counts(res, sc)
    assert c["trials"] == [n - j for j in range(N)]
    fam = montecarlo.obstacle_stage_family([{"obstacle_stages": c}])
    assert fam["n"] == sum(c["binding"]) and fam["zscore_all"]["n"] == sum(c["trials"])


def _script():
    return load_file(ROOT / "benchmarks" / "obstacle_montecarlo.py")


def test_script_subset_and_merge():
    om = _script()
    assert [c[0] for c in om.select(("chance",))] == ["chance"] * 3
    assert om.select(None) == om.COMBINATIONS
    with pytest.raises(ValueError, match="forms"):
        om.select(("chanse",))

    def study(entries, runs=2):
        return {"seed": 1, "runs": runs, "position_sd": 0.25, "T_sim": None, "wall_time_s": 3.0,
                "package_versions": {}, "variants": {"v": {"combinations": entries}}}

    def entry(form, **extra):
        return {"obstacles": form, "tightening": "cantelli", "eps": 0.1,
                "per_run": [{"run_index": 0, "collisions": 0, **extra}]}

    old = study([entry("penalty"), entry("chance")])
    merged = om.merge(json.loads(json.dumps(old)),
                      study([entry("chance", obstacle_stages={"kind": "position"})]))
    forms = [c["obstacles"] for c in merged["variants"]["v"]["combinations"]]
    assert forms == ["penalty", "chance"]
    assert "obstacle_stages" in merged["variants"]["v"]["combinations"][1]["per_run"][0]
    assert "obstacle_stages" not in merged["variants"]["v"]["combinations"][0]["per_run"][0]
    assert merged["reruns"][0]["combinations"] == ["chance cantelli 0.1"]
    with pytest.raises(ValueError, match="differs"):
        om.merge(json.loads(json.dumps(old)), study([entry("chance", collisions=1)]))
    # floats to rounding (a changed summation order), counts exactly
    base = study([entry("penalty"), entry("chance", iae_x=26.982005596735657, n=[1, 2])])
    om.merge(json.loads(json.dumps(base)),
             study([entry("chance", iae_x=26.9820055967007, n=[1, 2])]))
    for bad in ({"iae_x": 26.99, "n": [1, 2]}, {"iae_x": 26.982005596735657, "n": [1, 3]}):
        with pytest.raises(ValueError, match="differs"):
            om.merge(json.loads(json.dumps(base)), study([entry("chance", **bad)]))
    with pytest.raises(ValueError, match="runs"):
        om.merge(json.loads(json.dumps(old)), study([entry("chance")], runs=3))


def test_committed_study_has_the_stage_test_and_the_doc_is_in_sync():
    om = _script()
    saved = json.loads((ROOT / "docs" / "montecarlo" / "obstacles.json").read_text())
    fresh = om.refresh(json.loads(json.dumps(saved)))
    for v in saved["variants"].values():
        for c in v["combinations"]:
            cs = c["violation"]["obstacle"].get("conditional_stage")
            assert (cs is not None) == (c["obstacles"] == "chance")
            if cs:
                assert set(cs) >= {"rate", "n", "ci95", "method", "per_stage"}
                assert cs["n"] == sum(e["n"] for e in cs["per_stage"].values())
    assert json.dumps(fresh, sort_keys=True) == json.dumps(saved, sort_keys=True)
    assert om.stage_table(saved) in (ROOT / "docs" / "montecarlo.md").read_text()
