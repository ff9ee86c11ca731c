r"""The full discrete NLP of the deterministic MPC, solved by CasADi (IPOPT or fatrop).

This is the independent cross-check of the SQP loop (:ref:`choice-discretisation`): the same RK4
prediction model, the same cost and the same thrust box, but solved as one nonlinear program instead
of a sequence of convex subproblems. A converged SQP point is a KKT point of this NLP, so the two
must agree.

.. math::

    \min_{\Delta F}\ & \sum_{k=1}^{N-1}\|x_k - x^{ref}_k\|_Q^2 + \sum_{k=0}^{N-1}\|\Delta F_k\|_R^2
    + \|\xi_N - \xi^{ref}_N\|_{P_f}^2\\
    \text{s.t.}\ & x_{k+1} = f_d(x_k, F_k + \hat d),\quad F_k = F_{k-1} + \Delta F_k,
    \quad |F_{k,j}| \le F_{max}.

CasADi is optional (the ``test``, ``bench`` and ``lessons`` extras install it); importing this
module without it raises :class:`ImportError` with that advice.
"""

from __future__ import annotations

import numpy as np

from .mpc import stages
from .params import NF, NX

try:
    import casadi as ca
except ModuleNotFoundError as exc:  # pragma: no cover - depends on the environment
    raise ImportError(
        "pmpc_edu.nlp needs casadi: pip install 'pmpc-edu[test]' (or [bench], [lessons])"
    ) from exc

__all__ = ["discrete_cost", "CasadiNMPC"]


def discrete_cost(ctrl, x_hat, F_prev, d_hat, t, U) -> float:
    """Evaluate the NLP cost above for a thrust plan U (N, 4) with the numpy model
    (:func:`~pmpc_edu.mpc.stages.plan_cost` along :func:`~pmpc_edu.mpc.stages.rollout`).

    ``ctrl`` is a :class:`~pmpc_edu.mpc.sqp.SQPController` (its scenario and P_f).
    """
    sc = ctrl.scenario
    x_hat, d_hat, U = (np.asarray(a, float) for a in (x_hat, d_hat, U))
    X = stages.rollout(x_hat, U, d_hat, sc.usv, sc.mpc.Ts)
    reference = stages.preview_reference(sc, t, x_hat[2], d_hat)
    return stages.plan_cost(U, X, np.asarray(F_prev, float), reference, sc.mpc.Q, sc.mpc.R,
                            ctrl.P_f)


def _rk4_casadi(p, Ts):
    """CasADi function of one RK4 step of the USV model (same equations as model.dynamics)."""
    x = ca.SX.sym("x", NX)
    F = ca.SX.sym("F", NF)
    W, L = p.W_hull, p.L_hull
    T = np.array([[1, 1, 0, 0], [0, 0, -1, -1], [-W / 2, W / 2, -L / 2, L / 2]], float)

    def f(x, F):
        tau = ca.mtimes(ca.DM(T), F)
        psi, u, v, r = x[2], x[3], x[4], x[5]
        return ca.vertcat(
            u * ca.cos(psi) - v * ca.sin(psi),
            u * ca.sin(psi) + v * ca.cos(psi),
            r,
            (tau[0] + p.m * v * r - p.d_u * u) / p.m,
            (tau[1] - p.m * u * r - p.d_v * v - p.d_vr * r) / p.m,
            (tau[2] - p.d_rv * v - p.d_r * r) / p.Izz,
        )

    k1 = f(x, F)
    k2 = f(x + Ts / 2 * k1, F)
    k3 = f(x + Ts / 2 * k2, F)
    k4 = f(x + Ts * k3, F)
    return ca.Function("f_d", [x, F], [x + Ts / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


class CasadiNMPC:
    """The deterministic MPC of ``ctrl`` as one NLP in the stage-wise form of
    :ref:`choice-du-augmentation`, built once and re-solved with new parameters (x_hat, F_prev,
    d_hat, reference).

    State xi_k = (x_k, F_{k-1}) (10), control dF_k (4),
    xi_{k+1} = (f_d(x_k, F_{k-1} + dF_k + d_hat), F_{k-1} + dF_k), xi_0 = (x_hat, F_prev) by an
    equality, the thrust box as bounds on the F part of xi_1..xi_N. Every term is stage-wise,
    which is the structure fatrop needs (its gaps must read x_{k+1} - f(x_k, u_k)); IPOPT solves
    the same NLP.

    Parameters
    ----------
    ctrl : ProbabilisticNMPC
        Supplies the model, horizon, weights, terminal weight and reference.
    solver : {"ipopt", "fatrop"}
    input_bounds : bool
        Impose ``|F| <= F_max`` (nominal, untightened).
    tol : float
        Solver tolerance.
    """

    _NXI = NX + NF

    def __init__(self, ctrl, solver: str = "ipopt", input_bounds: bool = True, tol: float = 1e-10):
        if solver not in ("ipopt", "fatrop"):
            raise ValueError(f"solver must be 'ipopt' or 'fatrop', got {solver!r}")
        self.ctrl = ctrl
        N, cfg, nxi = ctrl.N, ctrl.scenario.mpc, self._NXI
        f_d = _rk4_casadi(ctrl.p, ctrl.Ts)
        # parameters: xi_0 = (x_hat, F_prev) (10), d_hat (4), reference (N+1, 6), xi_ref (10)
        par = ca.SX.sym("par", nxi + NF + (N + 1) * NX + nxi)
        d_hat = par[nxi:nxi + NF]
        o = nxi + NF
        ref = ca.reshape(par[o:o + (N + 1) * NX], NX, N + 1)
        xi_ref = par[o + (N + 1) * NX:]
        XI = [ca.SX.sym(f"xi{k}", nxi) for k in range(N + 1)]
        DF = [ca.SX.sym(f"dF{k}", NF) for k in range(N)]
        Qd, Rd = ca.DM(np.diag(cfg.Q)), ca.DM(np.diag(cfg.R))
        w, g, J = [], [XI[0] - par[:nxi]], 0
        for k in range(N):
            w += [XI[k], DF[k]]
            x, F = XI[k][:NX], XI[k][NX:] + DF[k]
            g.append(XI[k + 1] - ca.vertcat(f_d(x, F + d_hat), F))  # x_{k+1} - f(x_k, u_k)
            J += ca.mtimes([DF[k].T, Rd, DF[k]])
            if k >= 1:
                e = x - ref[:, k]
                J += ca.mtimes([e.T, Qd, e])
        w.append(XI[N])
        e_N = XI[N] - xi_ref
        J += ca.mtimes([e_N.T, ca.DM(ctrl.P_f), e_N])
        nlp = {"x": ca.vertcat(*w), "f": J, "g": ca.vertcat(*g), "p": par}
        if solver == "ipopt":
            opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": tol,
                    "ipopt.sb": "yes"}
        else:
            opts = {"print_time": False, "structure_detection": "auto",
                    "fatrop.print_level": 0, "fatrop.tol": max(tol, 1e-9), "debug": False,
                    "equality": [True] * ((N + 1) * nxi)}
        lbx, ubx = [], []
        box = cfg.F_max if input_bounds else np.inf
        for k in range(N + 1):
            b = box if k else np.inf
            lbx += [-np.inf] * NX + [-b] * NF
            ubx += [np.inf] * NX + [b] * NF
            if k < N:
                lbx += [-np.inf] * NF
                ubx += [np.inf] * NF
        self.solver = ca.nlpsol("nmpc", solver, nlp, opts)
        self.bounds = dict(lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        self.N, self.name = N, solver
        self._w0 = None

    def solve(self, x_hat, F_prev, d_hat, t):
        """Solve from (x_hat, F_prev, d_hat) at time t; warm-started from the last solution.

        Returns
        -------
        U : (N, 4) array, X : (N+1, 6) array, stats : dict (``success``, ``iter_count``,
        ``status``)
        """
        ctrl, N, nxi = self.ctrl, self.N, self._NXI
        x_hat = np.asarray(x_hat, float)
        F_prev = np.asarray(F_prev, float)
        reference = stages.preview_reference(ctrl.scenario, t, x_hat[2], np.asarray(d_hat, float))
        par = np.concatenate([x_hat, F_prev, d_hat, reference.x.ravel(), reference.xi_N])
        if self._w0 is None:
            self._w0 = np.tile(np.concatenate([x_hat, F_prev, np.zeros(NF)]), N + 1)[:-NF]
        sol = self.solver(x0=self._w0, p=par, **self.bounds)
        w = np.array(sol["x"]).ravel()
        self._w0 = w
        blk = nxi + NF
        XI = np.array([w[k * blk:k * blk + nxi] for k in range(N + 1)])
        st = self.solver.stats()
        stats = {
            "success": bool(st.get("success", False)),
            "iter_count": int(st.get("iter_count", -1)),
            "status": str(st.get("return_status", "")),
        }
        return XI[1:, NX:].copy(), XI[:, :NX].copy(), stats

    def shift(self):
        """Shift the warm start by one stage (call after applying the first input)."""
        if self._w0 is not None:
            blk, tail = self._NXI + NF, self._NXI
            w = self._w0
            self._w0 = np.r_[w[blk:], w[-tail - NF:-tail], w[-tail:]]
