r"""Eliminating the variables that one equality row defines (cvxpy's auxiliary variables).

cvxpy writes a cost term :math:`\lVert L z - c\rVert^2` of a DPP problem (``sum_squares`` of
a parameter-affine expression, every stage cost and the curvature of the subproblem,
:mod:`pmpc_edu.mpc.subproblem`) as a new variable :math:`t` with the equality row
:math:`t - L z = -c` and the cost :math:`t^T t`. The solver then factors a KKT system with
one more variable and one more row per such entry: at N = 20 the paper problem's cone program
has 570 variables of which 234 are of that kind.

A variable :math:`t_j` is *defined by a row* when, in the fixed sparsity pattern,

* it appears in exactly one constraint row :math:`r_j`, an equality (cvxpy's zero cone), with
  a coefficient :math:`a_j \ne 0` that does not depend on the parameters;
* it has no linear cost (:math:`q_j \equiv 0`) and no quadratic coupling to any other
  variable (:math:`P_{jk} \equiv 0` for :math:`k \ne j`; the diagonal :math:`w_j = P_{jj}` may
  depend on the parameters);
* no other defined variable uses the same row.

Then :math:`t = m_0 - M z` with :math:`M = D^{-1} A_{R,Z}`, :math:`m_0 = D^{-1} b_R`
(:math:`D = \mathrm{diag}(a)`, :math:`R` the defining rows, :math:`Z` the other variables),
and substituting it gives the **same** problem in :math:`z` alone,

.. math::

   \min_z\ & \tfrac12 z^T (P_{ZZ} + M^T W M) z + (q_Z - M^T W m_0)^T z
             + q_0 + \tfrac12 m_0^T W m_0\\
   \text{s.t.}\ & \text{the other rows of } A z + s = b,\quad s \in \mathcal K,

with :math:`W = \mathrm{diag}(w)`: the eliminated rows were equalities that :math:`t` alone
satisfies. Its solution :math:`(z^\star, y^\star)` gives the full one: :math:`t^\star = m_0 -
M z^\star`, the kept rows' multipliers unchanged, and the eliminated rows' from the
stationarity of the Lagrangian in :math:`t` (:math:`P x + q + A^T y = 0`, the conic
convention :math:`A x + s = b`, :math:`y \in \mathcal K^*`):
:math:`y_{r_j} = -w_j t_j^\star / a_j`. This is the classical elimination of variables by
equality constraints (Nocedal & Wright, *Numerical Optimization*, 2nd ed., §15.3); here it
undoes an auxiliary variable cvxpy introduced, so the solver factors the smaller system
(the stage blocks of :math:`M^T W M` are those of :math:`L^T L`).

The pattern of the reduced problem is fixed: it is built once from the structure (products of
ones, which cannot cancel), and every solve scatters its values into it.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["Elimination"]


def _keys(rows, cols, n_rows) -> np.ndarray:
    """Column-major linear index of (row, col) entries: sorted = CSC order."""
    return np.asarray(cols, np.int64) * n_rows + np.asarray(rows, np.int64)


class Elimination:
    """The data map of a cone program with its row-defined variables eliminated.

    It has the interface of :class:`~pmpc_edu.mpc.fastpath.DataMap` (``P``, ``A``, ``n``,
    ``m``, ``n_eq``, :meth:`apply`, :meth:`matrices`) for the reduced problem, plus
    :meth:`expand` from a reduced solution to the full one.

    Parameters
    ----------
    data_map : pmpc_edu.mpc.fastpath.DataMap
        The full program's map (its rows are ordered zero cone first: ``data_map.n_eq``
        equality rows).

    Attributes
    ----------
    eliminated : numpy.ndarray
        Indices of the eliminated variables in the full ``x``; ``rows`` their defining rows.
    kept, kept_rows : numpy.ndarray
        The other variables and rows (the reduced problem's, in order).
    """

    def __init__(self, data_map):
        self.full = data_map
        n, m, z = data_map.n, data_map.m, data_map.n_eq
        R, sl = data_map.R, data_map.slices
        P_up, A = data_map.P, data_map.A
        # --- the structure ------------------------------------------------------------
        p_rows = np.asarray(P_up.indices, np.int64)
        p_cols = np.repeat(np.arange(n), np.diff(P_up.indptr))
        coupled = np.zeros(n, bool)
        off = p_rows != p_cols
        coupled[p_rows[off]] = True
        coupled[p_cols[off]] = True
        R_csr = sp.csr_array(R)
        row_nnz = np.diff(R_csr.indptr)
        q_struct = row_nnz[np.arange(sl["q"].start, sl["q"].stop)] > 0
        a_rows = np.asarray(A.indices, np.int64)
        a_count = np.diff(A.indptr)
        a_start = sl["A"].start
        const = data_map.const_col
        chosen, rows, coef = [], [], []
        used = set()
        for j in np.flatnonzero((a_count == 1) & ~coupled & ~q_struct):
            k = int(A.indptr[j])  # the one entry of column j
            r = int(a_rows[k])
            if r >= z or r in used:
                continue
            lo, hi = R_csr.indptr[a_start + k], R_csr.indptr[a_start + k + 1]
            cols = R_csr.indices[lo:hi]
            vals = R_csr.data[lo:hi]
            if not (np.all(cols == const) and vals.size and vals.sum() != 0.0):
                continue  # the coefficient depends on the parameters (or is zero)
            chosen.append(j)
            rows.append(r)
            coef.append(float(vals.sum()))
            used.add(r)
        self.eliminated = np.asarray(chosen, np.int64)
        self.rows = np.asarray(rows, np.int64)
        self._inv_coef = 1.0 / np.asarray(coef, float)
        self.kept = np.setdiff1d(np.arange(n), self.eliminated)
        self.kept_rows = np.setdiff1d(np.arange(m), self.rows)
        self.n, self.m = self.kept.size, self.kept_rows.size
        self.n_eq = z - self.rows.size
        self._build_patterns(P_up, A, p_rows, p_cols)
        self._last = None

    @property
    def k(self) -> int:
        """Number of eliminated variables."""
        return int(self.eliminated.size)

    # ------------------------------------------------------------------ patterns
    def _build_patterns(self, P_up, A, p_rows, p_cols) -> None:
        full = self.full
        n_full, m_full = full.n, full.m
        new_col = np.full(n_full, -1, np.int64)
        new_col[self.kept] = np.arange(self.n)
        new_row = np.full(m_full, -1, np.int64)
        new_row[self.kept_rows] = np.arange(self.m)
        # A: entries in kept columns; the kept rows form the reduced A, the defining rows M
        a_rows = np.asarray(A.indices, np.int64)
        a_cols = np.repeat(np.arange(n_full), np.diff(A.indptr))
        row_pos = np.full(m_full, -1, np.int64)
        row_pos[self.rows] = np.arange(self.k)
        in_kept_col = new_col[a_cols] >= 0
        keep_a = np.flatnonzero(in_kept_col & (new_row[a_rows] >= 0))  # CSC order kept
        self._A_idx = keep_a
        self.A = sp.csc_array(
            (np.zeros(keep_a.size), new_row[a_rows[keep_a]],
             np.concatenate([[0], np.cumsum(np.bincount(new_col[a_cols[keep_a]],
                                                        minlength=self.n))])),
            shape=(self.m, self.n))
        # M: the defining rows' entries in kept columns, taken in CSR order (row, then column)
        m_ent = np.flatnonzero(in_kept_col & (row_pos[a_rows] >= 0))
        m_rows, m_cols = row_pos[a_rows[m_ent]], new_col[a_cols[m_ent]]
        order = np.lexsort((m_cols, m_rows))
        self._M_idx, self._M_rowpos = m_ent[order], m_rows[order]
        self._M = sp.csr_array(
            (np.ones(order.size), m_cols[order],
             np.concatenate([[0], np.cumsum(np.bincount(m_rows, minlength=self.k))])),
            shape=(self.k, self.n))
        # P: the kept block of the upper triangle, the eliminated diagonal (w), the product
        diag_of = np.full(n_full, -1, np.int64)
        d = np.flatnonzero(p_rows == p_cols)
        diag_of[p_rows[d]] = d
        w_idx = diag_of[self.eliminated]
        self._w_idx = w_idx  # -1: no diagonal entry in the pattern (w = 0)
        keep_p = np.flatnonzero((new_col[p_rows] >= 0) & (new_col[p_cols] >= 0))
        pz_key = _keys(new_col[p_rows[keep_p]], new_col[p_cols[keep_p]], self.n)
        # M^T W M by blocks: the rows with one and the same column support form a dense
        # block V (r x s), whose V^T W V fills the support's s x s entries; blocks of equal
        # shape are batched (at N = 20: the curvature's 10 x 20 stage blocks, and the costs')
        supports: dict = {}
        for t in range(self.k):
            cols = self._M.indices[self._M.indptr[t]:self._M.indptr[t + 1]]
            supports.setdefault(tuple(cols.tolist()), []).append(t)
        shapes: dict = {}
        for cols, rows in supports.items():
            shapes.setdefault((len(rows), len(cols)), []).append((rows, cols))
        groups, s_keys = [], []
        for (_, s_), members in shapes.items():
            rows = np.array([m_[0] for m_ in members], np.int64)  # (G, r)
            cols = np.array([m_[1] for m_ in members], np.int64).reshape(len(members), s_)
            data = self._M.indptr[rows][..., None] + np.arange(s_)  # (G, r, s) into M.data
            iu = np.triu_indices(s_)
            key = _keys(cols[:, iu[0]], cols[:, iu[1]], self.n)  # (G, s(s+1)/2), row <= col
            groups.append((rows, data, iu))
            s_keys.append(key.ravel())
        s_key = np.concatenate(s_keys) if s_keys else np.zeros(0, np.int64)
        keys = np.union1d(pz_key, s_key)
        self._groups = groups
        self._S_to = np.searchsorted(keys, s_key)
        self._P_keys = keys
        self._P_from = keep_p
        self._P_to = np.searchsorted(keys, pz_key)
        cols = keys // self.n
        self.P = sp.csc_array(
            (np.zeros(keys.size), (keys % self.n).astype(np.int64),
             np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=self.n))])),
            shape=(self.n, self.n))

    # ------------------------------------------------------------------ values
    def reduce(self, P_vals, q, q0, A_vals, b):
        """The reduced program's data ``(P_vals, q, q0, A_vals, b)`` from the full one's."""
        M = self._M
        vals = A_vals[self._M_idx] * self._inv_coef[self._M_rowpos]  # CSR order
        M.data = vals
        w = np.zeros(self.k)
        has_w = self._w_idx >= 0
        w[has_w] = P_vals[self._w_idx[has_w]]
        m0 = b[self.rows] * self._inv_coef
        P_r = np.zeros(self._P_keys.size)
        P_r[self._P_to] = P_vals[self._P_from]
        if self.k:
            parts = []
            for rows, data, iu in self._groups:
                V = vals[data]  # (G, r, s)
                S = np.matmul(np.swapaxes(V * w[rows][..., None], 1, 2), V)  # (G, s, s)
                parts.append(S[:, iu[0], iu[1]].ravel())
            P_r += np.bincount(self._S_to, weights=np.concatenate(parts),
                               minlength=P_r.size)
        wm0 = w * m0
        q_r = q[self.kept] - np.bincount(M.indices, weights=vals * wm0[self._M_rowpos],
                                         minlength=self.n)
        q0_r = q0 + 0.5 * float(m0 @ wm0)
        self._last = (w, m0)
        return P_r, q_r, q0_r, A_vals[self._A_idx], b[self.kept_rows]

    def apply(self, p):
        """The reduced data ``(P_vals, q, q0, A_vals, b)`` for the parameter vector ``p``."""
        return self.reduce(*self.full.apply(p))

    def matrices(self, P_vals, A_vals):
        """CSC matrices of the reduced patterns with the given values."""
        P = sp.csc_array((P_vals, self.P.indices, self.P.indptr), shape=self.P.shape)
        A = sp.csc_array((A_vals, self.A.indices, self.A.indptr), shape=self.A.shape)
        return P, A

    def expand(self, x, y=None):
        """The full program's primal ``x`` (and multipliers ``y``, conic convention) from a
        solution of the reduced program made with the data of the last :meth:`reduce`."""
        if self._last is None:
            raise RuntimeError("expand() needs the data of a reduce() first")
        w, m0 = self._last
        x = np.asarray(x, float)
        full_x = np.empty(self.full.n)
        full_x[self.kept] = x
        t = m0 - self._M @ x
        full_x[self.eliminated] = t
        if y is None:
            return full_x, None
        full_y = np.empty(self.full.m)
        full_y[self.kept_rows] = np.asarray(y, float)
        full_y[self.rows] = -w * t * self._inv_coef
        return full_x, full_y
