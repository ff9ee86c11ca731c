"""The obstacle-row statistic (choice-violation-statistic): per-step obstacle-row records, the
rate beyond the stage-1 row conditional on binding, and the obstacle Monte Carlo."""

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from support import load_file

from pmpc_edu import metrics, montecarlo
from pmpc_edu import obstacles as obs
from pmpc_edu.mpc.formulation import Formulation
from pmpc_edu.mpc.sqp import SQPController
from pmpc_edu.obstacles import Obstacle
from pmpc_edu.params import ObstacleNoise
from pmpc_edu.scenarios import load
from pmpc_edu.simulate import SimResult, simulate
from pmpc_edu.tightening import get_tightening

ROOT = Path(__file__).resolve().parents[1]


def _synthetic(p_bar, c_hat, x_next, margin, sigma, rows=None, kind="position", Ts=0.1):
    """A result-like object with one stage-1 row per step for one obstacle at rest at the
    origin: the row's normal from the predicted centre to the plan, bound R_o + n'c_hat."""
    n_steps = len(p_bar)
    normal = obs.unit_normals(p_bar, c_hat)
    R_o = 1.5
    slack = np.sum(normal * (p_bar - c_hat), axis=1) - R_o - margin
    has = np.ones(n_steps, bool) if rows is None else rows
    X1 = np.zeros((n_steps, 6))
    X1[:, :2] = p_bar
    x = np.zeros((n_steps + 1, 6))
    x[1:, :2] = x_next
    return SimpleNamespace(
        t=Ts * np.arange(n_steps + 1), x=x, X1=X1, meta={"obstacle_rows": kind},
        obs_has_row=has[:, None, None], obs_normal=normal[:, None, None, :],
        obs_bound=(R_o + np.sum(normal * c_hat, axis=1))[:, None, None],
        obs_margin=np.broadcast_to(margin, (n_steps,))[:, None, None],
        obs_slack=slack[:, None, None], obs_binding=(np.abs(slack) <= 1e-4)[:, None, None],
        obs_centre=c_hat[:, None, None, :],
        obs_sigma=np.broadcast_to(sigma, (n_steps,))[:, None, None])


def _scenario(R_o=1.5):
    """A scenario stand-in with one obstacle at rest at the origin (r_A + r_o + rho = R_o)."""
    ob = Obstacle("o", (0.0, 0.0), radius=0.5, rho=R_o - 0.5 - 0.5)
    return SimpleNamespace(obstacles=(ob,), usv=SimpleNamespace(r_A=0.5))


def test_records_on_hand_made_steps():
    # five steps, the plan straight above the obstacle (normal (0, 1)), R_o = 1.5, margin 0.2
    c_hat = np.zeros((5, 2))
    p_bar = np.array([[0, 1.7], [0, 1.7], [0, 1.9], [0, 1.7], [0, 1.6]], float)
    x_next = np.array([[0.0, 1.45], [1.2, 1.6], [0, 1.4], [0, 1.8], [0.9, 1.45]])
    res = _synthetic(p_bar, c_hat, x_next, margin=0.2, sigma=0.1)
    rec = metrics.obstacle_stage1_records(res, _scenario())
    np.testing.assert_array_equal(rec["binding"][:, 0], [True, True, False, True, False])
    np.testing.assert_array_equal(rec["infeasible"][:, 0], [False, False, False, False, True])
    # beyond the row n'(p - c) < R_o: steps 0, 2, 4; inside the disc: 0, 2 (step 4: 1.71 > 1.5)
    np.testing.assert_array_equal(rec["row_violated"][:, 0], [True, False, True, False, True])
    np.testing.assert_array_equal(rec["intrusion"][:, 0], [True, False, True, False, False])
    np.testing.assert_allclose(rec["z"][:, 0], [-2.5, -1.0, -5.0, 1.0, -1.5])
    from scipy import stats
    np.testing.assert_allclose(rec["p_model"][:, 0], stats.norm.cdf([-2, -2, -4, -2, -1]))
    counts = metrics.obstacle_stage1_counts(res, _scenario(), burn_in=0.1)
    assert counts["trials"] == 4 and counts["startup"] == {"trials": 1, "row_violations": 1}
    assert counts["binding"] == 2 and counts["binding_row_violations"] == 0
    assert counts["row_violations"] == 2 and counts["intrusions"] == 1


def test_velocity_and_absent_rows_have_no_eps_statistic():
    c_hat, p = np.zeros((3, 2)), np.array([[0, 1.7]] * 3, float)
    res = _synthetic(p, c_hat, p, 0.2, 0.1, kind="velocity")
    rec = metrics.obstacle_stage1_records(res, _scenario())
    assert rec["trial"].all() and rec["binding"].all() and not rec["row_violated"].any()
    res = _synthetic(p, c_hat, p, 0.2, 0.1, rows=np.array([True, False, True]))
    assert metrics.obstacle_stage1_counts(res, _scenario())["trials"] == 2
    with pytest.raises(ValueError, match="obstacle rows"):
        metrics.obstacle_stage1_records(SimpleNamespace(X1=None), _scenario())


@pytest.mark.parametrize("tightening, eps", [("gaussian", 0.1), ("gaussian", 0.2),
                                             ("cantelli", 0.1)])
def test_one_step_gaussian_at_a_binding_row_violates_at_the_predicted_rate(tightening, eps):
    """Independent check: plans put on the tightened chance row, the vessel's next position and
    the tracker's centre error drawn from the predicted Gaussians; the rate beyond the row about
    the true centre given binding is Phi(-kappa) (= eps for the Gaussian tightening), and the
    disc intrusion rate is below it."""
    rng = np.random.default_rng(7)
    T, R_o = 20000, 1.5
    S_x, S_o = np.array([[0.02, 0.004], [0.004, 0.01]]), np.array([[0.03, 0.0], [0.0, 0.05]])
    c_hat = rng.multivariate_normal(np.zeros(2), S_o, size=T)  # tracker estimate, truth at 0
    ang = rng.uniform(0, 2 * np.pi, T)
    n = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    kappa = get_tightening(tightening).kappa(eps)
    margin = obs.chance_margin(n, np.broadcast_to(S_x + S_o, (T, 2, 2)), kappa)
    p_bar = c_hat + (R_o + margin)[:, None] * n  # on the tightened row: n'p = R_o + n'c + m
    _, g = obs.halfplane_terms(p_bar, c_hat, R_o, margin)
    np.testing.assert_allclose(np.sum(n * p_bar, axis=1), g, atol=1e-12)
    x_next = p_bar + rng.multivariate_normal(np.zeros(2), S_x, size=T)
    res = _synthetic(p_bar, c_hat, x_next, margin, margin / kappa)
    counts = metrics.obstacle_stage1_counts(res, _scenario())
    assert counts["binding"] == T
    from scipy import stats
    want = stats.norm.cdf(-kappa)
    rate = counts["binding_row_violations"] / T
    assert abs(rate - want) <= 4 * np.sqrt(want * (1 - want) / T) + 1 / T
    if tightening == "gaussian":
        assert abs(rate - eps) <= 4 * np.sqrt(eps * (1 - eps) / T)
    assert counts["binding_intrusions"] <= counts["binding_row_violations"]
    assert abs(counts["predicted"] / T - want) < 1e-9  # the model's own probability
    z_sd = np.sqrt(counts["z_sumsq"] / counts["z_n"] - (counts["z_sum"] / counts["z_n"]) ** 2)
    assert abs(z_sd - 1.0) < 0.03  # the predicted sd is the realised one
    # split into 10 "runs": the between-runs interval of the pooled rate covers Phi(-kappa)
    rows = []
    for part in np.array_split(np.arange(T), 10):
        r = _synthetic(p_bar[part], c_hat[part], x_next[part], margin[part],
                       margin[part] / kappa)
        rows.append({"obstacle_stage1": metrics.obstacle_stage1_counts(r, _scenario())})
    fam = montecarlo.obstacle_conditional_family(rows)
    cd = fam["conditional"]
    assert set(cd) == {"rate", "n", "ci95", "method"} and cd["n"] == T
    assert cd["ci95"][0] <= want <= cd["ci95"][1]
    assert fam["binding_share"] == 1.0


@pytest.fixture(scope="module")
def chance_loop():
    sc = load("encounters", "stationary").replace(obstacle_noise=ObstacleNoise(position_sd=0.1))
    ctrl = SQPController(sc, Formulation.paper(obstacles="chance"))
    return sc, ctrl, simulate(sc, ctrl, seed=3, T_sim=7.0, progress=False)


def test_chance_loop_records_the_rows_it_imposed(chance_loop, tmp_path):
    sc, ctrl, res = chance_loop
    assert res.meta["obstacle_rows"] == "position"
    n_steps, N = len(res.F), sc.mpc.N
    assert res.obs_normal.shape == (n_steps, 1, N, 2) and res.obs_has_row.all()
    np.testing.assert_allclose(np.linalg.norm(res.obs_normal, axis=-1), 1.0)
    R_o = obs.safety_radius(sc.obstacles[0], sc.usv.r_A)
    np.testing.assert_allclose(res.obs_bound, R_o + np.sum(res.obs_normal * res.obs_centre, -1))
    kappa = ctrl.tightening.kappa(ctrl.eps)
    np.testing.assert_allclose(res.obs_margin, kappa * res.obs_sigma, rtol=1e-9, atol=1e-12)
    slack1 = np.sum(res.obs_normal[:, 0, 0] * res.X1[:, :2], 1) - res.obs_bound[:, 0, 0] \
        - res.obs_margin[:, 0, 0]
    np.testing.assert_allclose(res.obs_slack[:, 0, 0], slack1, atol=1e-12)
    imposed = ~res.fallback[:, None, None]
    np.testing.assert_array_equal(res.obs_binding,
                                  (np.abs(res.obs_slack) <= metrics.BINDING_TOL) & imposed)
    assert np.all(res.obs_sigma > 0)
    counts = metrics.obstacle_stage1_counts(res, sc)
    assert counts["trials"] == n_steps and 0 <= counts["binding"] <= n_steps
    # saved and loaded like the other records; a wrong shape is refused naming the array
    res.save(tmp_path / "run")
    back = SimResult.load(tmp_path / "run")
    for key in SimResult._OBSTACLE_ROWS:
        np.testing.assert_array_equal(getattr(back, key), getattr(res, key))
    bad = dataclasses.replace(res, obs_sigma=res.obs_sigma[:, :, :3])
    bad.save(tmp_path / "bad")
    with pytest.raises(ValueError, match="obs_sigma"):
        SimResult.load(tmp_path / "bad")


def test_vo_cone_loop_stage1_row_binds():
    """The velocity row of vo_cone has relative degree 1: its stage-1 row binds in a short
    seeded loop, and the binding flag follows the state rows' rule."""
    sc = load("encounters", "stationary")
    res = simulate(sc, SQPController(sc, Formulation.paper(obstacles="vo_cone")), seed=0,
                   T_sim=7.0, progress=False)
    assert res.meta["obstacle_rows"] == "velocity"
    rec = metrics.obstacle_stage1_records(res, sc)
    assert rec["binding"].sum() >= 1
    assert np.all(np.abs(rec["slack"][rec["binding"]]) <= metrics.BINDING_TOL)
    assert not rec["row_violated"].any()  # no eps statistic for a velocity row


def _script():
    return load_file(ROOT / "benchmarks" / "obstacle_montecarlo.py")


def test_obstacle_montecarlo_short_seeded(tmp_path):
    om = _script()
    combos = (("penalty", "cantelli", 0.1), ("chance", "gaussian", 0.1))
    study = om.run_study(("head_on",), combos, runs=2, seed=5, position_sd=0.25, T_sim=6.0)
    study = json.loads(json.dumps(study))  # what the committed JSON holds
    v = study["variants"]["head_on"]
    pen, ch = (c["violation"]["obstacle"] for c in v["combinations"])
    assert pen.get("binding_share") is None and pen["collision_runs"]["trials"] == 2
    assert set(ch["conditional"]) == {"rate", "n", "ci95", "method"}
    assert 0.0 <= ch["binding_share"] <= 1.0 and ch["kind"] == "position"
    assert ch["observed_vs_predicted"]["predicted"] >= 0.0
    # the table is regenerated from the per-run counts alone
    before = json.dumps(v["combinations"][1]["violation"]["obstacle"], sort_keys=True)
    om.refresh(study)
    assert json.dumps(v["combinations"][1]["violation"]["obstacle"], sort_keys=True) == before
    doc = tmp_path / "mc.md"
    doc.write_text("# title\n\ntext\n")
    om.write_doc(doc, study, "cmd")
    om.write_doc(doc, study, "cmd")  # replaced, not appended twice
    text = doc.read_text()
    assert text.count(om.BEGIN) == 1 and "| head_on | `chance` | gaussian, 0.1 |" in text
    assert study["package_versions"]["numpy"] and study["seed"] == 5
