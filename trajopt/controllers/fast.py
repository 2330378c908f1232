"""Fast backend of :class:`~trajopt.controllers.convex.ConvexMPC`: the same program, assembled once.

The cvxpy reference (:mod:`trajopt.controllers.convex`) re-canonicalises its DPP program at every
step. Here the program is written directly in Clarabel's standard form

    min 1/2 x^T P x + q^T x   s.t.   A x + s = b,   s in K = {0}^a x R_+^b x (S^4_+)^(H n),

with the sparsity pattern of ``P`` and ``A`` computed once per (scenario structure, horizon,
options) (:class:`_Pattern`); each MPC step recomputes only the numerical values (vectorised numpy
over stages, agents and edges: no Python loop over agents) and passes them to the same
:class:`clarabel.DefaultSolver` through its in-place data update (``DefaultSolver.update``, which
needs presolve and chordal decomposition off), so the solver's setup is done once.

The model is the reference's term for term (module docstring of :mod:`.convex`), written in
variables that describe the same feasible set:

* each lifted attitude is parametrised by ``X = A(Z)`` itself (9 numbers): on trace-one symmetric
  4 x 4 matrices ``A`` is an affine bijection with inverse ``Z = L(X) = (I + A^dagger(X)) / 4``
  (:func:`trajopt.lift.lift_of`), so ``Z >= 0, tr Z = 1`` becomes the single LMI
  ``svec(L(X)) in S^4_+`` and the equality ``tr Z = 1`` disappears;
* the bearing residuals ``y = r - D x`` are variables with cost ``1/2 |y|^2`` (the terminal cost
  adds ``1/2 y_H^T LM LM^T y_H``, since the reference's ``e = -y_H``): ``P`` is diagonal but for
  that block (``residuals="gram"`` puts ``D^T D`` into ``P`` instead: fewer variables, the same
  solve time; kept for comparison).

``tests/test_fast.py`` checks the equivalence without trusting either solver: the reference's
solution put into these data is feasible and has the reference's objective, and conversely.

Clarabel's ``PSDTriangleConeT(4)`` takes the upper triangle of a symmetric matrix column by column
with the off-diagonal entries scaled by ``sqrt(2)`` (so that the inner product is preserved; the
convention of cvxpy's Clarabel interface, ``PSD_TRIANGLE_KIND = UPPER``,
``PSD_SQRT2_SCALING = True``); :func:`svec_weights` gives that map.

What does not help (measured): an interior-point method
has no useful warm start (Clarabel offers none); eliminating ``v``, ``omega`` and ``y``
beforehand saves about 13% of the solve; the 4 x 4 blocks do not separate (the bearing terms
couple neighbours, the dynamics couple stages). A step is about 15-20 Clarabel iterations, each
dominated by one sparse LDL factorisation of the KKT system, whose fill grows faster than
linearly with N H on neighbourhood graphs (see :mod:`trajopt.bench`).

Neither does a first-order conic solver (measured, 7 agents, H = 10, the same standard-form
data): SCS 3.3 (ADMM with QDLDL and Anderson acceleration), warm-started from the previous
step's solution, needed a median of 400 iterations (190 ms per step) at ``eps = 1e-5``, with a
relative objective error up to 8e-5, and 575 iterations (266 ms) at ``eps = 1e-7``: two to three
times Clarabel's time. Nor, by a flop count, would a stage-wise (Riccati) factorisation at this
size: the bearing rows couple all agents within a stage, so each stage's Newton block is dense in
the 12 n state coordinates (``X``, ``p``), about ``H (12 n)^3 = 6e6`` multiply-adds per
factorisation (times a small constant), the same order as QDLDL's 2.7 ms for the whole sparse
KKT matrix (measured with the ``qdldl`` package on the same pattern).

The benchmark counts that work for the system solved here (:func:`trajopt.bench.kkt_work` on
:meth:`FastProgram.kkt_matrix`; counted, not a bound). Full run of 2026-12-16
(``benchmarks/results/``): at 7 agents, H = 10 the KKT system has order 5540, and one
factorisation under QDLDL's AMD ordering takes 3.0e6 multiply-adds (other labellings of the same
matrix give AMD orderings down to about 2.5e6). A step does 17 of them (median 16 iterations +
1). The ``qdldl`` package runs them at 1.16e9 per second: 43 ms, an estimate of half of the 85 ms
step (Clarabel's own Rust QDLDL is not timed separately; the rest is its triangular solves with
iterative refinement and the cone scalings). At one core's ``dgemm`` peak (3.5e10 per second)
the same work takes 1.4 ms. So the arithmetic does not exclude a step of a few milliseconds: that
would take a compiled interior-point method that factorises near the dense rate on fronts of at
most ~200 columns and spends little else per iteration, which Clarabel's supernodal option
(faer) does not do at this size (measured slower than QDLDL). The work grows like N^1.94 H^2.52
over the scaling grid (the step time so far like N^1.64 H^1.66); at N = 1000, H = 10 one
factorisation takes 8.7e10 multiply-adds (``benchmarks/kkt_work.py``), 2.5 s at one core's peak,
so a step of about 20 iterations needs some 50 s of arithmetic on one core (25 s on both at
peak), far from 1 s, under this formulation and ordering.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from trajopt.errors import InputError, recordable_error
from trajopt.lift import basis

Array = np.ndarray

#: Clarabel status -> the cvxpy status word the reference reports (cvxpy's CLARABEL.STATUS_MAP).
STATUS_MAP = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "user_limit",
    "MaxTime": "user_limit",
    "NumericalError": "solver_error",
    "InsufficientProgress": "solver_error",
    "Unsolved": "solver_error",
}
#: Settings the fast backend always uses (data updates need presolve and chordal decomposition
#: off; structural zeros of the fixed pattern must be kept).
BASE_SETTINGS: dict[str, Any] = {
    "verbose": False,
    "presolve_enable": False,
    "chordal_decomposition_enable": False,
    "input_sparse_dropzeros": False,
}

#: Upper-triangle, column-major order of a 4 x 4 symmetric matrix (Clarabel's triangle).
_TRIU_R = np.array([r for c in range(4) for r in range(c + 1)])
_TRIU_C = np.array([c for c in range(4) for r in range(c + 1)])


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


def status_word(status: object) -> str:
    """Clarabel's status word (``"Solved"``, ``"AlmostSolved"``, ...) of a solution's status."""
    return str(status).split(".")[-1]


class SolverError(RuntimeError):
    """Clarabel refused the data or failed inside (reported as status ``solver_error``)."""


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


def vee_of_rt(R: Array) -> Array:
    """``V (..., 3, 9)`` with ``vee(R^T X) = V @ vec(X)`` (row-major vec, skew part only).

    ``(R^T X)_ab = sum_c R_ca X_cb``; vee of the skew part of M is
    ``1/2 (M_21 - M_12, M_02 - M_20, M_10 - M_01)``.
    """
    S = np.zeros((3, 3, 3))  # S[row, a, b]: coefficient of M_ab in vee(M)[row]
    for row, (a, b) in enumerate(((2, 1), (0, 2), (1, 0))):
        S[row, a, b] += 0.5
        S[row, b, a] -= 0.5
    # V[row, c, b] = sum_a S[row, a, b] R[c, a]
    V = np.einsum("rab,...ca->...rcb", S, R)
    return V.reshape(R.shape[:-2] + (3, 9))


@dataclass(frozen=True)
class StepData:
    """Numerical data of one MPC step (the values of the reference's cvxpy parameters).

    Shapes: ``p0 (n, 3)``; ``pbar (H, n, 3)`` nominal positions of stages 1..H; ``R (H+1, n, 3,
    3)`` nominal attitudes of stages 0..H; ``c (H, n, 3)``, ``t (H, n)`` vee and trace of
    ``Rbar_k^T Rbar_{k+1}``; ``vbar (H, n, 3)``; ``d (H, n, 3)`` ``= eps Rbar_k vbar_k``;
    ``lin (H, n, 9)``, ``J (H, m, 3, 3)``, ``K (H, m, 3, 9)``, ``r (H, m, 3)`` the bearing model
    of stages 1..H (:func:`~trajopt.controllers.convex.bearing_model_data`, neighbours folded in
    for ``coupling="agent"``); ``gq (H, q, 3)`` separation directions, ``dsafe``; ``LM (3m, 3m)``
    factor of the terminal cost (``None`` without one); ``rho`` the position trust radius.
    """

    p0: Array
    pbar: Array
    rho: float
    R: Array
    c: Array
    t: Array
    vbar: Array
    d: Array
    lin: Array
    J: Array
    K: Array
    r: Array
    gq: Array | None
    dsafe: float
    LM: Array | None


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


class _Value:
    """Holds a solution block, like a cvxpy Variable's ``.value``."""

    def __init__(self) -> None:
        self.value: Array | None = None


class SolverStats:
    """Clarabel's iteration count and solve time of the last attempt (cvxpy's names)."""

    def __init__(self, num_iters: int | None = None, solve_time: float | None = None) -> None:
        self.num_iters = num_iters
        self.solve_time = solve_time


def separation_price(penalty: float, d_safe: float) -> float:
    """Price per unit length of the separation slack: ``penalty`` per unit of violation relative
    to ``d_safe`` (so the exact penalty stays exact at every formation scale); ``penalty`` itself
    when ``d_safe = 0`` (``safety=0``: the constraint only keeps pairs from swapping sides)."""
    return float(penalty) / d_safe if d_safe > 0 else float(penalty)


class ConicProblem:
    """The assembled conic program and its persistent Clarabel solver.

    :meth:`solve` takes Clarabel settings as keyword arguments (the reference passes the same
    dictionaries to cvxpy) and sets :attr:`status` (cvxpy's words, :data:`STATUS_MAP`),
    :attr:`x`, :attr:`value` (objective including the constant) and :attr:`solver_stats`.
    """

    def __init__(self, program: FastProgram) -> None:
        self._program = program
        self._solver: Any = None
        self._opts: dict[str, Any] | None = None
        self.status: str | None = None
        self.value: float | None = None
        self.value_dual: float | None = None
        self.x: Array | None = None
        self.solver_stats: SolverStats | None = None
        self.solver_word: str | None = None  # Clarabel's own status word of the last solve
        self.wall_time = float("nan")

    def is_dcp(self, dpp: bool = False) -> bool:
        """True: the program is convex by construction (``P`` a sum of PSD Gram and weight blocks,
        convex cones) and, like a DPP program, changes only numerically between solves (fixed
        pattern). Kept under cvxpy's name so that code written for either backend runs."""
        return self._program.finalized

    def solve(self, **settings: Any) -> float | None:
        """Solve with the current data; ``settings`` override :data:`BASE_SETTINGS`."""
        import clarabel

        prog = self._program
        opts = {**BASE_SETTINGS, **settings}
        self.status, self.value, self.x = None, None, None
        self.value_dual = None
        self.solver_stats = None
        self.solver_word = None
        t0 = time.perf_counter()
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
                    prog.P_matrix(), prog.q, prog.A_matrix(), prog.b, prog.cones, st
                )
            elif st is not None:
                self._solver.update(P=prog.P_data, q=prog.q, A=prog.A_data, b=prog.b, settings=st)
            else:
                self._solver.update(P=prog.P_data, q=prog.q, A=prog.A_data, b=prog.b)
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
        self.solver_word = word
        self.status = STATUS_MAP.get(word, "solver_error")
        self.solver_stats = SolverStats(int(sol.iterations), float(sol.solve_time))
        self.wall_time = time.perf_counter() - t0
        if self.status in ("optimal", "optimal_inaccurate"):
            self.x = np.asarray(sol.x, dtype=float)
            self.value = prog.objective(self.x)
            self.value_dual = float(sol.obj_val_dual) + prog.const
        return self.value


class FastProgram:
    """ConvexMPC's program in Clarabel's standard form with a fixed sparsity pattern.

    Built from the scenario structure and the controller's options; :meth:`fill` sets the values
    of one step from a :class:`StepData`. Variable layout (stage ``k = 0..H-1`` holds stage
    ``k + 1``, block ``b = k n + i``): ``vec(X)`` 9 per block (row-major), ``v``, ``omega``,
    ``p`` 3 per block, the separation slacks ``sigma`` (H per pair), then

    * ``residuals="aux"`` (default): the bearing residuals ``y = r - D x`` (3 per edge and stage)
      as variables, with cost ``1/2 |y|^2`` (plus ``1/2 y_H^T LM LM^T y_H`` for the terminal
      cost, ``e_H = -y_H``): ``P`` is diagonal but for the terminal block, and the KKT system
      stays as sparse as the graph;
    * ``residuals="gram"``: ``P = D^T D`` on the original variables (fewer variables, denser
      ``P``), and the terminal error ``e`` (3m) as in the reference.
    """

    def __init__(
        self,
        n: int,
        edges: NDArray[np.int_],
        pairs: NDArray[np.int_],
        horizon: int,
        eps: float,
        W1: Array,
        W2: Array,
        v_max: float,
        omega_max: float,
        cos_floor: float,
        bearing_model: str,
        coupling: str,
        terminal: str | None,
        fix_positions: bool,
        separation_penalty: float,
        residuals: str = "aux",
    ) -> None:
        import clarabel

        if residuals not in ("aux", "gram"):
            raise InputError(f"residuals must be 'aux' or 'gram', got {residuals!r}")
        self.finalized = False
        H = int(horizon)
        m = len(edges)
        npq = len(pairs)
        nb = H * n
        aux = residuals == "aux"
        self.residuals = residuals
        self.n, self.m, self.H, self.npairs = n, m, H, npq
        self.eps = float(eps)
        self.cos_floor = float(cos_floor)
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
        self.nrows = count
        self.rows = rows
        self.cones = []
        if n_zero:
            self.cones.append(clarabel.ZeroConeT(n_zero))
        if n_nonneg:
            self.cones.append(clarabel.NonnegativeConeT(n_nonneg))
        self.cones += [clarabel.PSDTriangleConeT(4) for _ in range(nb)]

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
        self._separation_penalty = float(separation_penalty)
        self._q0 = q0
        self._eye_y = np.eye(3 * m)
        # current data
        self.P_data = Pm.base.copy()
        self.A_data = A.base.copy()
        self.q = q0.copy()
        self.b = b0.copy()
        self.const = 0.0
        self._D: Array | None = None  # last residual data D (H, m, 3, L) and r (H, m, 3)
        self._r: Array | None = None
        self.prob = ConicProblem(self)
        # the last solution, shaped like the reference's variables: v, w, p (H, 3n), X (H, n, 3, 3)
        self.v, self.w, self.p, self.X = _Value(), _Value(), _Value(), _Value()
        self.finalized = True

    # ------------------------------------------------------------------ data
    def P_matrix(self) -> sp.csc_matrix:
        return self._P.matrix(self.P_data)

    def A_matrix(self) -> sp.csc_matrix:
        return self._A.matrix(self.A_data)

    def kkt_matrix(self) -> sp.csc_matrix:
        """A quasi-definite matrix with the sparsity pattern of Clarabel's KKT system.

        Clarabel factorises ``[[P + sigma I, A^T], [A, -H_s]]`` at every iteration, with
        ``H_s`` block diagonal by cone: diagonal for the zero and nonnegative cones, a dense
        10 x 10 block (the Nesterov-Todd scaling) for each ``PSDTriangleConeT(4)`` (Clarabel's
        documentation, "KKT system"). The values returned here are not the solver's: ones on
        the fixed patterns of ``P`` and ``A`` (so that no entry cancels, whatever this step's
        numbers), a diagonally dominant ``P`` block and ``-(I + 0.1 J)`` per PSD block (``J`` all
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
        b[rows["trust"][0].ravel()] = (d.rho + d.pbar).ravel()
        b[rows["trust"][1].ravel()] = (d.rho - d.pbar).ravel()
        if self.npairs:
            b[rows["sep"].ravel()] = -d.dsafe
        self.b = b
        # ---- P, q, constant
        q = self._q0.copy()
        q[self._iX.ravel()] += d.lin.ravel()
        if self.npairs:  # price per unit length: relative to d_safe (see convex.SEPARATION_PENALTY)
            q[self._iS.ravel()] = separation_price(self._separation_penalty, d.dsafe)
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

    # ------------------------------------------------------------------ solution
    def objective(self, x: Array) -> float:
        """``1/2 x^T P x + q^T x + const`` with the current data (P stored upper-triangular).

        With ``residuals="aux"`` the residual variables are recomputed from the other blocks
        first (``y = r - D x``), so that the value is the reference's objective at the other
        blocks even when ``x`` is not the solver's (e.g. with rounded attitudes).
        """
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
        """Blocks of a solution vector: ``X (H, n, 3, 3)``, ``v, w, p (H, n, 3)``,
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

    def store(self, x: Array | None) -> None:
        """Set :attr:`v`, :attr:`w`, :attr:`p` (``(H, 3n)``) and :attr:`X` from a solution
        (``None``: no solution, every value ``None``)."""
        if x is None:
            self.v.value = self.w.value = self.p.value = self.X.value = None
            return
        blocks = self.split(x)
        H, n = self.H, self.n
        self.v.value = blocks["v"].reshape(H, 3 * n)
        self.w.value = blocks["w"].reshape(H, 3 * n)
        self.p.value = blocks["p"].reshape(H, 3 * n)
        self.X.value = blocks["X"]

    def assemble(self, X: Array, v: Array, w: Array, p: Array, sigma: Array | None = None) -> Array:
        """The variable vector of given blocks (``X (H, n, 3, 3)``, ``v, w, p (H, n, 3)``,
        ``sigma (H * pairs,)``); residuals and the terminal error are computed from them."""
        x = np.zeros(self.nx)
        o = self.offsets
        nb = self.H * self.n
        x[o["X"] : o["X"] + 9 * nb] = np.reshape(X, -1)
        x[o["v"] : o["v"] + 3 * nb] = np.reshape(v, -1)
        x[o["w"] : o["w"] + 3 * nb] = np.reshape(w, -1)
        x[o["p"] : o["p"] + 3 * nb] = np.reshape(p, -1)
        if sigma is not None:
            x[o["sigma"] : o["sigma"] + self.H * self.npairs] = np.reshape(sigma, -1)
        if self.residuals == "aux":
            return self._with_residuals(x)
        if self.terminal == "lqr":  # e = -(r - D x) at the last stage: rows "term"
            r = self.rows["term"].ravel()
            x[o["e"] : o["e"] + 3 * self.m] = self.b[r] - self.A_matrix()[r] @ x
        return x

    def violation(self, x: Array) -> dict[str, float]:
        """Largest violation of each cone by ``x``: ``|A x - b|`` on the equalities, the
        negative part of ``b - A x`` on the inequalities, of ``lambda_min(L(X))`` on the LMIs."""
        s = self.b - self.A_matrix() @ x
        n_zero = sum(len(r.ravel()) for k, r in self.rows.items() if k in _ZERO_ROWS)
        psd = self.rows["psd"].ravel()
        zr, c, wgt = svec_weights()
        S = np.zeros((self.H * self.n, 4, 4))
        sv = s[psd].reshape(-1, 10) / wgt
        S[:, zr, c] = sv
        S[:, c, zr] = sv
        return {
            "zero": float(np.abs(s[:n_zero]).max(initial=0.0)),
            "nonneg": float(np.maximum(-s[n_zero : psd[0]], 0.0).max(initial=0.0)),
            "psd": float(np.maximum(-np.linalg.eigvalsh(S)[:, 0], 0.0).max(initial=0.0)),
        }

    def with_attitudes(self, x: Array, X: Array) -> Array:
        """A copy of ``x`` with the attitude block replaced by ``X (H, n, 3, 3)``."""
        y = x.copy()
        o = self.offsets["X"]
        y[o : o + 9 * self.H * self.n] = X.reshape(-1)
        return y


__all__ = ["ConicProblem", "FastProgram", "StepData", "lift_rows", "svec_weights", "vee_of_rt"]
