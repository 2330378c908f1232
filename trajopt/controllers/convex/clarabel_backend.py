"""The direct Clarabel backend of ConvexMPC: the program assembled once in Clarabel's standard form.

The cvxpy reference (:mod:`.cvxpy_backend`) re-canonicalises its DPP program at every step. Here
the same program is written directly as

    min 1/2 x^T P x + q^T x   s.t.   A x + s = b,   s in K = {0}^a x R_+^b x (S^4_+)^(H n),

with the sparsity pattern of ``P`` and ``A`` computed once per program structure
(:class:`_Pattern`); a step recomputes only the numbers (vectorised over stages, agents and
edges) and hands them to the same :class:`clarabel.DefaultSolver` through its in-place data
update, so the solver's set-up is done once.

Variables that describe the same feasible set as the reference's:

* each lifted attitude is parametrised by ``X = A(Z)`` itself (9 numbers): on trace-one symmetric
  4 x 4 matrices ``A`` is an affine bijection with inverse ``Z = L(X) = (I + A^dagger(X)) / 4``
  (:func:`trajopt.lift.lift_of`), so ``Z >= 0, tr Z = 1`` becomes the single LMI
  ``svec(L(X)) in S^4_+``;
* the bearing residuals ``y = r - D x`` are variables with cost ``1/2 |y|^2`` (the terminal cost
  adds ``1/2 y_H^T LM LM^T y_H``): ``P`` is diagonal but for that block, so the KKT system is as
  sparse as the graph (``residuals="gram"`` puts ``D^T D`` into ``P`` instead).

Clarabel's ``PSDTriangleConeT(4)`` takes the upper triangle of a symmetric matrix column by column
with the off-diagonal entries scaled by ``sqrt(2)`` (cvxpy's convention too); :func:`svec_weights`
gives that map. Solve times and what did not speed the solve up: ``docs/performance.md``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from trajopt.controllers.convex.backend import STATUS_MAP, Attempt, status_word
from trajopt.controllers.convex.model import (
    Plan,
    ProgramSpec,
    StepData,
    expmap_weight,
    separation_price,
    separation_slack,
    sym_of_rt,
    vee_of_rt,
)
from trajopt.errors import InputError, recordable_error
from trajopt.lift import basis

Array = np.ndarray

#: Settings every solve uses (data updates need presolve and chordal decomposition off;
#: structural zeros of the fixed pattern must be kept).
BASE_SETTINGS: dict[str, Any] = {
    "verbose": False,
    "presolve_enable": False,
    "chordal_decomposition_enable": False,
    "input_sparse_dropzeros": False,
}
#: Clarabel settings that a data update cannot change (a new solver is set up instead).
_IMMUTABLE_SETTINGS = (
    "equilibrate_enable",
    "equilibrate_max_iter",
    "equilibrate_min_scaling",
    "equilibrate_max_scaling",
    "presolve_enable",
    "chordal_decomposition_enable",
    "chordal_decomposition_merge_method",
    "chordal_decomposition_compact",
    "chordal_decomposition_complete_dual",
    "direct_kkt_solver",
    "direct_solve_method",
    "input_sparse_dropzeros",
    "max_threads",
)
#: Row groups of the zero cone, in their order (they come first).
_ZERO_ROWS = ("att", "pos", "fix", "res", "term")
#: Upper-triangle, column-major order of a 4 x 4 symmetric matrix (Clarabel's triangle).
_TRIU_R = np.array([r for c in range(4) for r in range(c + 1)])
_TRIU_C = np.array([c for c in range(4) for r in range(c + 1)])


class SolverError(RuntimeError):
    """Clarabel refused the data or failed inside (an attempt with status ``solver_error``)."""


def svec_weights() -> tuple[NDArray[np.int_], NDArray[np.int_], Array]:
    """Rows, columns and weights of Clarabel's triangle: ``s_t = w_t Z[r_t, c_t]``, ``t < 10``.

    The upper triangle by columns, off-diagonal entries scaled by ``sqrt(2)``, so that
    ``<s(Z), s(Y)> = <Z, Y>``.
    """
    w = np.where(_TRIU_R == _TRIU_C, 1.0, np.sqrt(2.0))
    return _TRIU_R, _TRIU_C, w


def lift_rows() -> tuple[Array, Array]:
    """``svec(L(X)) = c0 + G vec(X)`` with ``L(X) = (I + A^dagger(X)) / 4`` (row-major vec(X)).

    Returns ``G (10, 9)`` and ``c0 (10,)``.
    """
    r, c, w = svec_weights()
    A = basis(3).reshape(9, 4, 4)  # A[3a + b] = A_ab, so A^dagger(X) = sum_j vec(X)_j A[j]
    G = (w[:, None] * A[:, r, c].T) / 4.0
    c0 = w * (r == c) / 4.0
    return G, c0


class _Pattern:
    """Sparse matrix with a fixed pattern assembled from (row, col) pieces and value arrays.

    Pieces are registered once (constant ones with their values, variable ones without); every
    fill passes the variable pieces' values in registration order and gets the CSC data vector
    (duplicates summed), in the order of :attr:`indices` / :attr:`indptr`.
    """

    def __init__(self, shape: tuple[int, int], upper: bool = False) -> None:
        self.shape = shape
        self.upper = upper
        self._const: list[tuple[Array, Array, Array]] = []
        self._var: list[tuple[Array, Array, Array | None]] = []

    def add(self, rows: Array, cols: Array, values: Array | None = None) -> None:
        """Register a piece; ``values`` given: constant, else filled at every step.

        For an upper-triangular matrix, entries below the diagonal are dropped (the caller
        passes both halves of symmetric blocks or only the upper one; a variable piece's mask is
        kept so that its values can be passed whole).
        """
        rows, cols = np.broadcast_arrays(np.asarray(rows, np.int64), np.asarray(cols, np.int64))
        shape = rows.shape
        rows, cols = rows.ravel(), cols.ravel()
        keep = rows <= cols if self.upper else None
        if values is not None:
            values = np.broadcast_to(np.asarray(values, dtype=float), shape).ravel()
            if keep is not None:
                rows, cols, values = rows[keep], cols[keep], values[keep]
            self._const.append((rows, cols, values))
        else:
            if keep is not None and keep.all():
                keep = None
            self._var.append((rows, cols, keep))

    def finalize(self) -> None:
        """Compute the CSC pattern and the maps from pieces to data slots."""
        nr, nc = self.shape
        parts_r = [p[0] for p in self._const]
        parts_c = [p[1] for p in self._const]
        var_r, var_c = [], []
        self._masks: list[Array | None] = []
        for rows, cols, keep in self._var:
            var_r.append(rows if keep is None else rows[keep])
            var_c.append(cols if keep is None else cols[keep])
            self._masks.append(keep)
        allr = np.concatenate(parts_r + var_r) if parts_r + var_r else np.zeros(0, np.int64)
        allc = np.concatenate(parts_c + var_c) if parts_c + var_c else np.zeros(0, np.int64)
        key = allc * nr + allr
        uniq, inv = np.unique(key, return_inverse=True)
        self.nnz = len(uniq)
        self.indices = (uniq % nr).astype(np.int64)
        cols = uniq // nr
        self.indptr = np.zeros(nc + 1, dtype=np.int64)
        np.cumsum(np.bincount(cols, minlength=nc), out=self.indptr[1:])
        nconst = sum(len(p[0]) for p in self._const)
        cvals = (
            np.concatenate([p[2] for p in self._const]) if self._const else np.zeros(0, dtype=float)
        )
        self.base = np.bincount(inv[:nconst], weights=cvals, minlength=self.nnz)
        self._var_inv = inv[nconst:]
        self._var_sizes = [len(r) for r in var_r]

    def fill(self, values: list[Array]) -> Array:
        """CSC data for the variable pieces' ``values`` (each raveled to its piece's size)."""
        if not self._var:
            return self.base.copy()
        flat = []
        for v, keep, size in zip(values, self._masks, self._var_sizes, strict=True):
            v = np.asarray(v, dtype=float).ravel()
            if keep is not None:
                v = v[keep]
            if v.size != size:  # pragma: no cover - an assembly error, not a user error
                raise RuntimeError(f"pattern piece expects {size} values, got {v.size}")
            flat.append(v)
        return self.base + np.bincount(
            self._var_inv, weights=np.concatenate(flat), minlength=self.nnz
        )

    def matrix(self, data: Array) -> sp.csc_matrix:
        return sp.csc_matrix((data, self.indices.copy(), self.indptr.copy()), shape=self.shape)


class ClarabelBackend:
    """ConvexMPC's program in Clarabel's standard form with a fixed sparsity pattern.

    Built from a :class:`~.model.ProgramSpec`; :meth:`fill` sets one step's numbers and
    :meth:`solve` runs the persistent Clarabel solver on them (in-place data update when the
    settings allow it). Variable layout (stage ``k = 0..H-1`` holds stage ``k + 1``, block
    ``b = k n + i``): ``vec(X)`` 9 per block (row-major), ``v``, ``omega``, ``p`` 3 per block, the
    separation slacks ``sigma`` (H per pair), then the bearing residuals ``y`` (``residuals=
    "aux"``, 3 per edge and stage) or, with ``residuals="gram"`` and a terminal cost, the terminal
    error ``e`` (3 per edge).

    Examples
    --------
    >>> from trajopt import scenario as S
    >>> from trajopt.controllers import ConvexMPC
    >>> sc = S.paper_rigid(0)
    >>> c = ConvexMPC(horizon=1)
    >>> c.reset(sc)
    >>> prog = c.program
    >>> type(prog).__name__, prog.nx, prog.nrows, prog.kkt_matrix().shape
    ('ClarabelBackend', 207, 347, (554, 554))
    """

    def __init__(self, spec: ProgramSpec, residuals: str = "aux") -> None:
        import clarabel

        if residuals not in ("aux", "gram"):
            raise InputError(f"residuals must be 'aux' or 'gram', got {residuals!r}")
        n, edges, pairs = spec.n, spec.edges, spec.pairs
        v_max, omega_max = spec.v_max, spec.omega_max
        bearing_model, coupling, terminal = spec.bearing_model, spec.coupling, spec.terminal
        fix_positions = spec.fix_positions
        W1, W2 = spec.W1, spec.W2
        self.spec = spec
        H = int(spec.horizon)
        m = len(edges)
        npq = len(pairs)
        nb = H * n
        aux = residuals == "aux"
        self.residuals = residuals
        self.n, self.m, self.H, self.npairs = n, m, H, npq
        self.eps = float(spec.eps)
        self.cos_floor = float(spec.cos_floor)
        self.bearing_model, self.coupling, self.terminal = bearing_model, coupling, terminal
        self.edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        self.pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        lqr = terminal == "lqr"
        # ---------------------------------------------------------------- variables
        sizes = {
            "X": 9 * nb,
            "v": 3 * nb,
            "w": 3 * nb,
            "p": 3 * nb,
            "sigma": H * npq,
            "y": 3 * H * m if aux else 0,
            "e": 3 * m if (lqr and not aux) else 0,
        }
        self.offsets = {}
        nx = 0
        for key, size in sizes.items():
            self.offsets[key] = nx
            nx += size
        self.nx = nx
        o = self.offsets
        blk = np.arange(nb).reshape(H, n)
        iX = o["X"] + 9 * blk[..., None] + np.arange(9)  # (H, n, 9)
        iV = o["v"] + 3 * blk[..., None] + np.arange(3)  # (H, n, 3)
        iW = o["w"] + 3 * blk[..., None] + np.arange(3)
        iP = o["p"] + 3 * blk[..., None] + np.arange(3)
        iS = o["sigma"] + np.arange(H * npq).reshape(H, npq)
        iY = o["y"] + np.arange(3 * H * m).reshape(H, m, 3)
        iE = o["e"] + np.arange(3 * m).reshape(m, 3)
        self._iX = iX
        ei, ej = self.edges[:, 0], self.edges[:, 1]
        # columns of the residual's linear part D = [J on p_i, -J on p_j (joint), K on X_i]
        cols = [iP[:, ei]]  # (H, m, 3)
        if coupling == "joint":
            cols.append(iP[:, ej])
        if bearing_model != "split":
            cols.append(iX[:, ei])
        dcols = np.concatenate(cols, axis=-1)  # (H, m, L)
        self._dcols = dcols
        # ---------------------------------------------------------------- rows
        rows: dict[str, Array] = {}
        count = 0

        def take(name: str, shape: tuple[int, ...]) -> Array:
            nonlocal count
            size = int(np.prod(shape))
            rows[name] = count + np.arange(size).reshape(shape)
            count += size
            return rows[name]

        # zero cone
        r_att = take("att", (H, n, 3))
        r_pos = take("pos", (H, n, 3))
        r_fix = take("fix", (H, n, 3)) if fix_positions else None
        r_res = take("res", (H, m, 3)) if aux else None
        r_term = take("term", (m, 3)) if (lqr and not aux) else None
        n_zero = count
        # nonnegative cone
        r_ang = take("ang", (H, n))
        r_tru = take("trust", (2, H, n, 3))
        r_sep = take("sep", (H, npq))
        r_sig = take("sig", (H, npq))
        r_vb = take("vbox", (2, H, n, 3)) if np.isfinite(v_max) else None
        r_wb = take("wbox", (2, H, n, 3)) if np.isfinite(omega_max) else None
        n_nonneg = count - n_zero
        r_psd = take("psd", (H, n, 10))
        second = spec.attitude_model == "second_order"
        self.second_order = second
        r_exp = take("expmap", (H, n, 10)) if second else None
        self.nrows = count
        self.rows = rows
        self.cones = []
        if n_zero:
            self.cones.append(clarabel.ZeroConeT(n_zero))
        if n_nonneg:
            self.cones.append(clarabel.NonnegativeConeT(n_nonneg))
        self.cones += [clarabel.PSDTriangleConeT(4) for _ in range(nb * (2 if second else 1))]

        # Every variable piece is filled by :meth:`fill` in this registration order.
        A = _Pattern((count, nx))
        b0 = np.zeros(count)
        # attitude: V(R_k) x_k - V(R_{k+1}) x_{k-1} - eps w_k = c_k  (c_0 = 0, no x_{-1} term)
        A.add(r_att[..., :, None], iX[:, :, None, :])  # var: V(R_k)
        A.add(r_att[1:, :, :, None], iX[:-1, :, None, :])  # var: -V(R_{k+1})
        A.add(r_att, iW, -self.eps)
        # positions: p_k - p_{k-1} - eps R_k v_k - eps X_{k-1} vbar_k = -d_k  (p_0 row: = p0)
        A.add(r_pos, iP, 1.0)
        A.add(r_pos[1:], iP[:-1], -1.0)
        A.add(r_pos[..., :, None], iV[:, :, None, :])  # var: -eps R_k; (R v)_a = R_ac v_c
        # (X vbar)_a = sum_c X_ac vbar_c: row a, column 3a + c
        A.add(r_pos[1:, :, :, None], iX[:-1].reshape(H - 1, n, 3, 3))  # var: -eps vbar
        if r_fix is not None:
            A.add(r_fix, iV, 1.0)
        if r_res is not None:
            # y + D x = r
            A.add(r_res, iY, 1.0)
            A.add(r_res[..., :, None], dcols[:, :, None, :])  # var: D
        if r_term is not None:
            # e - D x = -r at the last stage
            A.add(r_term, iE, 1.0)
            A.add(r_term[:, :, None], dcols[H - 1][:, None, :])  # var: -D_H
        # angle: -<R_k, X_k> - <R_{k+1}, X_{k-1}> + s = -(cos_floor + t_k)
        A.add(r_ang[..., None], iX)  # var: -vec(R_k)
        A.add(r_ang[1:, :, None], iX[:-1])  # var: -vec(R_{k+1})
        # trust region: p + s = rho + pbar, -p + s = rho - pbar
        A.add(r_tru[0], iP, 1.0)
        A.add(r_tru[1], iP, -1.0)
        if npq:
            qi, qj = self.pairs[:, 0], self.pairs[:, 1]
            # -gq.(p_i - p_j) - sigma + s = -dsafe
            A.add(r_sep[..., None], iP[:, qi])  # var: -gq
            A.add(r_sep[..., None], iP[:, qj])  # var: gq
            A.add(r_sep, iS, -1.0)
            A.add(r_sig, iS, -1.0)
        if r_vb is not None:
            A.add(r_vb[0], iV, 1.0)
            A.add(r_vb[1], iV, -1.0)
            b0[r_vb.ravel()] = v_max
        if r_wb is not None:
            A.add(r_wb[0], iW, 1.0)
            A.add(r_wb[1], iW, -1.0)
            b0[r_wb.ravel()] = omega_max
        # LMI: s = svec(L(X)) = c0 + G x  ->  A = -G, b = c0
        G, c0 = lift_rows()
        A.add(r_psd[..., :, None], iX[:, :, None, :], -G)
        b0[r_psd.reshape(-1, 10)] = c0
        if r_exp is not None:
            # second-order exp map: s = svec([[W, omega], [omega^T, 1]]) with W affine in the
            # attitudes (model.expmap_weight of the linearised sym(X_k^T X_{k+1}))
            tr_, tc_, tw_ = svec_weights()
            wpart, opart = np.nonzero(tc_ < 3)[0], np.nonzero((tc_ == 3) & (tr_ < 3))[0]
            self._exp_parts = (wpart, tr_[wpart], tc_[wpart], tw_[wpart])
            A.add(r_exp[..., wpart, None], iX[:, :, None, :])  # var: -w_t dW/dX_{k+1}
            A.add(r_exp[1:, :, wpart, None], iX[:-1, :, None, :])  # var: -w_t dW/dX_k
            A.add(r_exp[..., opart], iW[..., tr_[opart]], -tw_[opart])
            b0[r_exp[..., tc_ == 3][..., -1].ravel()] = 1.0  # the corner entry (3, 3)
        A.finalize()
        self._A = A
        self._b0 = b0
        # ---------------------------------------------------------------- objective
        Pm = _Pattern((nx, nx), upper=True)
        Pm.add(iV[..., :, None], iV[..., None, :], W1)
        Pm.add(iW[..., :, None], iW[..., None, :], W2)
        if aux:
            if lqr:  # 1/2 |y|^2 at every stage; the last stage adds 1/2 y^T M y (var)
                Pm.add(iY[:-1], iY[:-1], 1.0)
                last = iY[-1].reshape(-1)
                Pm.add(last[:, None], last[None, :])  # var: I + M
            else:
                Pm.add(iY, iY, 1.0)
        else:
            Pm.add(dcols[..., :, None], dcols[..., None, :])  # var: D^T D
            if lqr:
                e = iE.reshape(-1)
                Pm.add(e[:, None], e[None, :])  # var: M
        Pm.finalize()
        self._P = Pm
        q0 = np.zeros(nx)
        self._iS = iS
        self._separation_penalty = float(spec.separation_penalty)
        self._q0 = q0
        self._eye_y = np.eye(3 * m)
        self._solver: Any = None
        self._opts: dict[str, Any] | None = None
        self.data: StepData | None = None
        self.P_data = Pm.base.copy()
        self.A_data = A.base.copy()
        self.q = q0.copy()
        self.b = b0.copy()
        self.const = 0.0
        self._D: Array | None = None  # last residual data D (H, m, 3, L) and r (H, m, 3)
        self._r: Array | None = None
        self._xbar = np.zeros(nx)  # the point the solver's deviations are taken from
        self._q_dev, self._b_dev = self.q, self.b

    # ------------------------------------------------------------------ data
    def P_matrix(self) -> sp.csc_matrix:
        """``P`` of the filled program (upper triangle)."""
        return self._P.matrix(self.P_data)

    def A_matrix(self) -> sp.csc_matrix:
        """``A`` of the filled program."""
        return self._A.matrix(self.A_data)

    def kkt_matrix(self) -> sp.csc_matrix:
        """A quasi-definite matrix with the sparsity pattern of Clarabel's KKT system.

        Clarabel factorises ``[[P + sigma I, A^T], [A, -H_s]]`` at every iteration, with
        ``H_s`` block diagonal by cone: diagonal for the zero and nonnegative cones, a dense
        10 x 10 block (the Nesterov-Todd scaling) for each ``PSDTriangleConeT(4)``. The values
        are not the solver's: ones on the fixed patterns of ``P`` and ``A`` (so that no entry
        cancels), a diagonally dominant ``P`` block and ``-(I + 0.1 J)`` per PSD block (``J`` all
        ones), so that the matrix is quasi-definite; the pattern, hence the fill and the work of
        a factorisation under a given ordering, is the solver's.
        """
        P = self._P.matrix(np.ones(self._P.nnz))
        P = P + sp.triu(P, 1).T
        P = P + sp.diags(np.asarray(abs(P).sum(axis=1)).ravel() + 1.0)
        A = self._A.matrix(np.ones(self._A.nnz))
        m = A.shape[0]
        n_psd = sum(1 for c in self.cones if type(c).__name__ == "PSDTriangleConeT")
        first = m - 10 * n_psd  # the PSD rows come last, 10 per cone
        block = sp.csc_matrix(np.eye(10) + 0.1 * np.ones((10, 10)))
        Hs = sp.block_diag([sp.eye(first)] + [block] * n_psd, format="csc")
        return sp.bmat([[P, A.T], [A, -Hs]], format="csc")

    def fill(self, d: StepData) -> None:
        """Set ``P, q, A, b`` and the objective constant from one step's data (vectorised)."""
        self.data = d
        H, n, eps = self.H, self.n, self.eps
        aux, lqr = self.residuals == "aux", self.terminal == "lqr"
        rows = self.rows
        R = d.R
        Rk = R[:-1]
        parts = [d.J]
        if self.coupling == "joint":
            parts.append(-d.J)
        if self.bearing_model != "split":
            parts.append(d.K)
        D = np.concatenate(parts, axis=-1)  # (H, m, 3, L)
        self._D, self._r = D, d.r
        # ---- A, in the registration order of __init__
        a_vals = [
            vee_of_rt(Rk),
            -vee_of_rt(R[2:]),
            -eps * Rk,
            -eps * np.broadcast_to(d.vbar[1:, :, None, :], (H - 1, n, 3, 3)),
        ]
        if aux:
            a_vals.append(D)
        elif lqr:
            a_vals.append(-D[-1])
        a_vals += [-Rk.reshape(H, n, 9), -R[2:].reshape(H - 1, n, 9)]
        if self.npairs:
            a_vals += [-d.gq, d.gq]
        if self.second_order:
            a_exp, b_exp = self._expmap_data(d)
            a_vals += a_exp
        self.A_data = self._A.fill(a_vals)
        # ---- b
        b = self._b0.copy()
        b[rows["att"][1:].ravel()] = d.c[1:].ravel()
        b[rows["pos"][0].ravel()] = d.p0.ravel()
        b[rows["pos"][1:].ravel()] = -d.d[1:].ravel()
        if aux:
            b[rows["res"].ravel()] = d.r.ravel()
        elif lqr:
            b[rows["term"].ravel()] = -d.r[-1].ravel()
        ang = np.full((H, n), -self.cos_floor)
        ang[1:] -= d.t[1:]
        b[rows["ang"].ravel()] = ang.ravel()
        rho = d.rho[:, None, None]
        b[rows["trust"][0].ravel()] = (rho + d.pbar).ravel()
        b[rows["trust"][1].ravel()] = (rho - d.pbar).ravel()
        if self.npairs:
            b[rows["sep"]] = -d.dsafe[None, :]
        if self.second_order:
            wpart = self._exp_parts[0]
            b[rows["expmap"][..., wpart].ravel()] = b_exp.ravel()
        self.b = b
        # ---- P, q, constant
        q = self._q0.copy()
        q[self._iX.ravel()] += d.lin.ravel()
        if self.npairs:  # price per unit length, relative to the radius (model.SEPARATION_PENALTY)
            q[self._iS] = separation_price(self._separation_penalty, d.dsafe)[None, :]
        if aux:
            p_vals = [self._eye_y + d.LM @ d.LM.T] if lqr else []
            self.const = 0.0
        else:
            p_vals = [np.einsum("kesa,kesb->keab", D, D)]
            if lqr:
                p_vals.append(d.LM @ d.LM.T)
            Dr = np.einsum("kesa,kes->kea", D, d.r)
            q -= np.bincount(self._dcols.ravel(), weights=Dr.ravel(), minlength=self.nx)
            self.const = 0.5 * float(np.sum(d.r * d.r))
        self.P_data = self._P.fill(p_vals)
        self.q = q
        self._deviations(d)

    def _expmap_data(self, d: StepData) -> tuple[list[Array], Array]:
        """Coefficients of the second-order rows: ``W = W0 + L_k vec(X_{k+1}) + L'_k vec(X_k)``
        with ``L_k`` from ``sym(Rbar_k^T X_{k+1})``, ``L'_k`` from ``sym(Rbar_{k+1}^T X_k)``
        (stages k >= 1) and ``W0`` from ``-I - sym(Rbar_k^T Rbar_{k+1})`` (``-I`` at k = 0), in
        Clarabel's triangle: ``A = -w_t L``, ``b = w_t W0``."""
        R, eps = d.R, self.eps
        _, r, c, w = self._exp_parts

        def lin(T: Array) -> Array:  # (..., 3, 3, 9) -> (..., 6, 9) of the triangle
            Wl = expmap_weight(np.moveaxis(T, -1, -3), eps, constant=False)
            return -w[:, None] * np.moveaxis(Wl, -3, -1)[..., r, c, :]

        S0 = np.zeros_like(R[1:])
        assert d.sym is not None
        S0[1:] = d.sym[1:]
        W0 = expmap_weight(-S0, eps, constant=False) - expmap_weight(
            np.broadcast_to(np.eye(3), S0.shape), eps, constant=False
        )
        return [lin(sym_of_rt(R[:-1])), lin(sym_of_rt(R[2:]))], w * W0[..., r, c]

    def _deviations(self, d: StepData) -> None:
        """The solver works in deviations ``dx = x - xbar`` from the nominal point ``xbar``
        (nominal attitudes, positions and inputs, least separation slacks): ``q + P xbar`` and
        ``b - A xbar``. Its objective is then the change from the nominal, free of the alignment's
        large constant (about ``-m H``), so that its relative gap tolerance is relative to what
        the step can still gain."""
        xbar = self.assemble(Plan(v=d.vbar, omega=d.c / self.eps, p=d.pbar, X=d.R[1:]))
        Pu = self.P_matrix()
        self._xbar = xbar
        self._q_dev = self.q + Pu @ xbar + Pu.T @ xbar - Pu.diagonal() * xbar
        self._b_dev = self.b - self.A_matrix() @ xbar

    # ------------------------------------------------------------------ solve
    def solve(self, settings: Mapping[str, Any]) -> Attempt:
        """Solve the filled program; ``settings`` (Clarabel's names) override
        :data:`BASE_SETTINGS`. An exception inside Clarabel (a Rust panic included) drops the
        solver, so that the next solve sets up a fresh one, and is raised as
        :class:`SolverError`."""
        import clarabel

        opts = {**BASE_SETTINGS, **settings}
        try:
            old = self._opts
            fresh = (
                self._solver is None
                or old is None
                or any(opts.get(k) != old.get(k) for k in _IMMUTABLE_SETTINGS)
                or not self._solver.is_data_update_allowed()
            )
            st = None
            if fresh or opts != old:
                st = clarabel.DefaultSettings()
                for k, v in opts.items():
                    setattr(st, k, v)
            if fresh:
                self._solver = None
                self._solver = clarabel.DefaultSolver(
                    self.P_matrix(), self._q_dev, self.A_matrix(), self._b_dev, self.cones, st
                )
            elif st is not None:
                self._solver.update(
                    P=self.P_data, q=self._q_dev, A=self.A_data, b=self._b_dev, settings=st
                )
            else:
                self._solver.update(P=self.P_data, q=self._q_dev, A=self.A_data, b=self._b_dev)
            self._opts = opts
            sol = self._solver.solve()
        except BaseException as exc:  # a Rust panic surfaces as pyo3's PanicException
            if not recordable_error(exc):
                raise
            self._solver, self._opts = None, None
            if isinstance(exc, Exception):
                raise SolverError(f"Clarabel: {type(exc).__name__}: {exc}") from None
            raise SolverError(f"Clarabel panicked: {exc}") from None
        word = status_word(sol.status)
        status = STATUS_MAP.get(word, "solver_error")
        plan = objective = None
        if status in ("optimal", "optimal_inaccurate"):
            x = self._xbar + np.asarray(sol.x, dtype=float)
            plan = self.plan_of(x)
            objective = self._objective_x(x)
        return Attempt(
            status=status,
            solver_word=word,
            iterations=int(sol.iterations),
            solve_time=float(sol.solve_time),
            plan=plan,
            objective=objective,
        )

    # ------------------------------------------------------------------ points
    def objective(self, plan: Plan) -> float:
        """The objective of a point (residuals and terminal error recomputed from it)."""
        return self._objective_x(self.assemble(plan))

    def _objective_x(self, x: Array) -> float:
        """``1/2 x^T P x + q^T x + const`` with the current data (P stored upper-triangular),
        the residual variables recomputed from the other blocks first (``y = r - D x``)."""
        if self.residuals == "aux":
            x = self._with_residuals(x)
        Pu = self.P_matrix()
        return float(x @ (Pu @ x) - 0.5 * np.sum(Pu.diagonal() * x * x) + self.q @ x + self.const)

    def _with_residuals(self, x: Array) -> Array:
        r = self.rows["res"].ravel()
        o = self.offsets["y"]
        size = 3 * self.H * self.m
        y = x.copy()
        y[o : o + size] = 0.0
        # rows "res": y + D x = r, so y = r - (A x)_res with y zeroed
        y[o : o + size] = self.b[r] - (self.A_matrix() @ y)[r]
        return y

    def split(self, x: Array) -> dict[str, Array]:
        """Blocks of a variable vector: ``X (H, n, 3, 3)``, ``v, w, p (H, n, 3)``,
        ``sigma (H * pairs,)`` and the bearing residuals ``y = r - D x (H, m, 3)``."""
        H, n, m = self.H, self.n, self.m
        o = self.offsets
        nb = H * n
        if self.residuals == "aux":
            y = x[o["y"] : o["y"] + 3 * H * m].reshape(H, m, 3)
        else:  # y = r - D x with the last filled data
            y = self._r - np.einsum("kesl,kel->kes", self._D, x[self._dcols])
        return {
            "X": x[o["X"] : o["X"] + 9 * nb].reshape(H, n, 3, 3),
            "v": x[o["v"] : o["v"] + 3 * nb].reshape(H, n, 3),
            "w": x[o["w"] : o["w"] + 3 * nb].reshape(H, n, 3),
            "p": x[o["p"] : o["p"] + 3 * nb].reshape(H, n, 3),
            "sigma": x[o["sigma"] : o["sigma"] + H * self.npairs],
            "y": y,
        }

    def plan_of(self, x: Array) -> Plan:
        """The :class:`~.model.Plan` of a variable vector (copies)."""
        b = self.split(x)
        return Plan(
            v=b["v"].copy(), omega=b["w"].copy(), p=b["p"].copy(), X=b["X"].copy(),
            sigma=b["sigma"].copy(),
        )  # fmt: skip

    def assemble(self, plan: Plan) -> Array:
        """The variable vector of a point; residuals and the terminal error are computed from it,
        and the slacks too when ``plan.sigma`` is ``None``."""
        x = np.zeros(self.nx)
        o = self.offsets
        nb = self.H * self.n
        x[o["X"] : o["X"] + 9 * nb] = np.reshape(plan.X, -1)
        x[o["v"] : o["v"] + 3 * nb] = np.reshape(plan.v, -1)
        x[o["w"] : o["w"] + 3 * nb] = np.reshape(plan.omega, -1)
        x[o["p"] : o["p"] + 3 * nb] = np.reshape(plan.p, -1)
        sigma = plan.sigma
        if sigma is None and self.data is not None:
            sigma = separation_slack(self.data, self.pairs, np.reshape(plan.p, (self.H, self.n, 3)))
        if sigma is not None and self.npairs:
            x[o["sigma"] : o["sigma"] + self.H * self.npairs] = np.reshape(sigma, -1)
        if self.residuals == "aux":
            return self._with_residuals(x)
        if self.terminal == "lqr":  # e = -(r - D x) at the last stage: rows "term"
            r = self.rows["term"].ravel()
            x[o["e"] : o["e"] + 3 * self.m] = self.b[r] - self.A_matrix()[r] @ x
        return x

    def violations(self, plan: Plan) -> dict[str, float]:
        """Largest violation of each cone by a point: ``|A x - b|`` on the equalities, the
        negative part of ``b - A x`` on the inequalities, of ``lambda_min(L(X))`` on the LMIs."""
        x = self.assemble(plan)
        s = self.b - self.A_matrix() @ x
        n_zero = sum(len(r.ravel()) for k, r in self.rows.items() if k in _ZERO_ROWS)
        psd = self.rows["psd"].ravel()
        if self.second_order:
            psd = np.concatenate([psd, self.rows["expmap"].ravel()])
        zr, c, wgt = svec_weights()
        sv = s[psd].reshape(-1, 10) / wgt
        S = np.zeros((len(sv), 4, 4))
        S[:, zr, c] = sv
        S[:, c, zr] = sv
        return {
            "equality": float(np.abs(s[:n_zero]).max(initial=0.0)),
            "inequality": float(np.maximum(-s[n_zero : psd[0]], 0.0).max(initial=0.0)),
            "psd": float(np.maximum(-np.linalg.eigvalsh(S)[:, 0], 0.0).max(initial=0.0)),
        }


__all__ = ["BASE_SETTINGS", "ClarabelBackend", "SolverError", "lift_rows", "svec_weights"]
