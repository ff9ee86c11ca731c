r"""The full discrete NLP of the deterministic MPC, solved by CasADi (IPOPT or fatrop).

This is the independent cross-check of the SQP loop (SPEC D4): the same RK4 prediction model,
the same cost and the same thrust box, but solved as one nonlinear program instead of a sequence
of convex subproblems. A converged SQP point is a KKT point of this NLP, so the two must agree.

.. math::

    \min_{\Delta F}\ \sum_{k=1}^{N-1}\|x_k - x^{ref}_k\|_Q^2 + \sum_{k=0}^{N-1}\|\Delta F_k\|_R^2
    + \|\xi_N - \xi^{ref}_N\|_{P_f}^2
    \quad\text{s.t.}\quad x_{k+1} = f_d(x_k, F_k + \hat d),\ F_k = F_{k-1} + \Delta F_k,
    \ |F_{k,j}| \le F_{max}.

CasADi is optional (the ``test``, ``bench`` and ``lessons`` extras install it); importing this
module without it raises :class:`ImportError` with that advice.
"""

from __future__ import annotations

import numpy as np

from .params import NF, NX

try:
    import casadi as ca
except ModuleNotFoundError as exc:  # pragma: no cover - depends on the environment
    raise ImportError(
        "pmpc_edu.nlp needs casadi: pip install 'pmpc-edu[test]' (or [bench], [lessons])"
    ) from exc

__all__ = ["discrete_cost", "CasadiNMPC"]


def discrete_cost(ctrl, x_hat, F_prev, d_hat, t, U) -> float:
    """Evaluate the NLP cost above for a thrust plan U (N, 4) with the numpy model.

    ``ctrl`` is a :class:`~pmpc_edu.controller.ProbabilisticNMPC` (for N, Ts, Q, R, P_f and the
    reference).
    """
    U = np.asarray(U, float)
    X = ctrl._rollout(np.asarray(x_hat, float), U, np.asarray(d_hat, float))
    ref, xi_ref = ctrl._reference(t, x_hat[2], np.asarray(d_hat, float))
    Q = ctrl.scenario.mpc.Q
    e = X[1:-1] - ref[1:-1]
    dU = np.diff(np.vstack([F_prev, U]), axis=0)
    xi_err = np.concatenate([X[-1], U[-1]]) - xi_ref
    return float(
        np.sum(Q * e**2) + np.sum(ctrl.scenario.mpc.R * dU**2) + xi_err @ ctrl.P_f @ xi_err
    )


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
    """Multiple-shooting NLP of the deterministic MPC of ``ctrl``, built once, re-solved with
    new parameters (x_hat, F_prev, d_hat, reference).

    Parameters
    ----------
    ctrl : ProbabilisticNMPC
        Supplies the model, horizon, weights, terminal weight and reference.
    solver : {"ipopt", "fatrop"}
    input_bounds : bool
        Impose |F| <= F_max (nominal, untightened).
    tol : float
        Solver tolerance.
    """

    def __init__(self, ctrl, solver: str = "ipopt", input_bounds: bool = True, tol: float = 1e-10):
        if solver not in ("ipopt", "fatrop"):
            raise ValueError(f"solver must be 'ipopt' or 'fatrop', got {solver!r}")
        self.ctrl = ctrl
        N, cfg = ctrl.N, ctrl.scenario.mpc
        f_d = _rk4_casadi(ctrl.p, ctrl.Ts)
        # parameters: x_hat (6), F_prev (4), d_hat (4), reference (N+1, 6), xi_ref (10)
        npar = NX + 2 * NF + (N + 1) * NX + NX + NF
        par = ca.SX.sym("par", npar)
        x_hat, F_prev, d_hat = par[:NX], par[NX:NX + NF], par[NX + NF:NX + 2 * NF]
        o = NX + 2 * NF
        ref = ca.reshape(par[o:o + (N + 1) * NX], NX, N + 1)
        xi_ref = par[o + (N + 1) * NX:]
        w, lbw, ubw, g, lbg, ubg = [], [], [], [], [], []
        Fmax = cfg.F_max if input_bounds else np.inf
        J = 0
        xk, Fk_prev = x_hat, F_prev
        Qd, Rd = ca.DM(np.diag(cfg.Q)), ca.DM(np.diag(cfg.R))
        for k in range(N):  # stage order (F_k, x_{k+1}) keeps the structure fatrop expects
            Fk = ca.SX.sym(f"F{k}", NF)
            w.append(Fk)
            lbw += [-Fmax] * NF
            ubw += [Fmax] * NF
            dF = Fk - Fk_prev
            J += ca.mtimes([dF.T, Rd, dF])
            xn = ca.SX.sym(f"x{k + 1}", NX)
            w.append(xn)
            lbw += [-np.inf] * NX
            ubw += [np.inf] * NX
            g.append(f_d(xk, Fk + d_hat) - xn)
            lbg += [0.0] * NX
            ubg += [0.0] * NX
            if k + 1 < N:
                e = xn - ref[:, k + 1]
                J += ca.mtimes([e.T, Qd, e])
            xk, Fk_prev = xn, Fk
        xi_err = ca.vertcat(xk, Fk_prev) - xi_ref
        J += ca.mtimes([xi_err.T, ca.DM(ctrl.P_f), xi_err])
        nlp = {"x": ca.vertcat(*w), "f": J, "g": ca.vertcat(*g), "p": par}
        if solver == "ipopt":
            opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": tol,
                    "ipopt.sb": "yes"}
        else:
            opts = {"print_time": False, "structure_detection": "auto",
                    "fatrop.print_level": 0, "fatrop.tol": tol, "debug": False,
                    "equality": [True] * (N * NX)}
        self.solver = ca.nlpsol("nmpc", solver, nlp, opts)
        self.bounds = dict(lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        self.N, self.name = N, solver
        self._w0 = None

    def solve(self, x_hat, F_prev, d_hat, t):
        """Solve from (x_hat, F_prev, d_hat) at time t; warm-started from the last solution.

        Returns
        -------
        U : (N, 4) array, X : (N+1, 6) array, stats : dict (``success``, ``iter_count``, ``t_wall``)
        """
        ctrl, N = self.ctrl, self.N
        x_hat = np.asarray(x_hat, float)
        ref, xi_ref = ctrl._reference(t, x_hat[2], np.asarray(d_hat, float))
        par = np.concatenate([x_hat, F_prev, d_hat, ref.ravel(), xi_ref])
        if self._w0 is None:
            self._w0 = np.tile(np.concatenate([F_prev, x_hat]), N)
        sol = self.solver(x0=self._w0, p=par, **self.bounds)
        w = np.array(sol["x"]).ravel()
        self._w0 = w
        blocks = w.reshape(N, NF + NX)
        U, Xs = blocks[:, :NF], blocks[:, NF:]
        X = np.vstack([x_hat, Xs])
        st = self.solver.stats()
        stats = {
            "success": bool(st.get("success", False)),
            "iter_count": int(st.get("iter_count", -1)),
            "t_wall": float(st.get("t_wall_total", float("nan"))),
            "status": str(st.get("return_status", "")),
        }
        return U, X, stats

    def shift(self):
        """Shift the warm start by one stage (call after applying the first input)."""
        if self._w0 is not None:
            b = self._w0.reshape(self.N, NF + NX)
            self._w0 = np.vstack([b[1:], b[-1:]]).ravel()

