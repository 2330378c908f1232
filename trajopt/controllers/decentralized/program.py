"""One agent's step program of the decentralized convex MPC, in stage form.

Agent i's program is ConvexMPC's step program (``docs/formulation.md`` section 10) restricted to
agent i's variables, every term that involves agent i kept and its neighbours' variables held at
their latest broadcast (section 14). It is written in the stage form of a batched
interior-point solver for stage-wise QPs with small PSD cones,

    min  sum_k 1/2 x_k'Q_k x_k + q_k'x_k + 1/2 u_k'R_k u_k + r_k'u_k + const
    s.t. x_{k+1} = A_k x_k + B_k u_k + b_k,   lo_k <= C_k x_k + D_k u_k <= hi_k,
         svec(F0_k) + F_k x_k in S^4_+  (k = 1..H),

one problem per agent, all of a batch with the same dimensions (:class:`StagePrograms`; the field
names and shapes are those of ``trajopt.solvers.OCPProblem``). Per stage:

* state ``x_k = (vec M_k, p_k)`` (12): the lifted attitude in the nominal's frame,
  ``M_k = Rbar_k^T X_k`` (row-major vec), and the position; ``x_0 = (vec I, p_0)``;
* input ``u_k = (v_k, omega_k, s_k, sigma_k)``: velocities, the 6 free entries ``s_k`` of the
  symmetric part of ``N_k = Rbar_k^T X_{k+1}``, one separation slack per guarded pair (slot);
* dynamics: the chordal attitude row fixes the skew part of ``N_k``,
  ``vee(N_k) = eps omega_k - vee(M_k^T Q_k) + vee(Q_k)`` with ``Q_k = Rbar_k^T Rbar_{k+1}``, so
  ``M_{k+1} = Q_k^T (Sym(s_k) + hat(vee(N_k)))`` is linear; the position row is
  ``p_{k+1} = p_k + eps Rbar_k v_k + eps Rbar_k (M_k - I) vbar_k``;
* rows: the position trust box, the input boxes, the rotation trust row
  ``tr Sym(s_k) + <M_k, Q_k> - tr Q_k >= cos_floor``, and per slot the separation row of stage
  ``k + 1`` (through the position dynamics) with its slack, ``sigma >= 0``;
* the LMI ``svec(L(Rbar_k M_k)) in S^4_+`` (the conv(SO(3)) lift, eq. (27));
* cost: the energy, the slack price, and the bearing model of every edge agent i measures or is
  measured by (:class:`BearingTerms`), a quadratic in ``x_k`` after eliminating the residuals.

The map from ``(X, v, omega, p)`` to ``(x, u)`` is a bijection on each agent's block, so the
program is the centralized one's restriction (tested against ConvexMPC's Clarabel backend).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from trajopt.controllers.convex.clarabel_backend import lift_rows
from trajopt.controllers.convex.model import bearing_model_data, separation_price, vee_of_rt
from trajopt.lie import vee

Array = np.ndarray

#: State size: vec(M) (9, row-major) then p (3).
NX = 12
#: Inputs before the slacks: v (3), omega (3), s (6).
NU0 = 12
#: Rows before the slots: trust box (3), v box (3), omega box (3), rotation trust (1).
NC0 = 10
#: Inputs of one LMI (svec of a 4 x 4 matrix).
ND = 10

#: vec(Sym(s)) = SYM9 @ s, s = (s00, s11, s22, s01, s02, s12).
SYM9 = np.zeros((9, 6))
for _t, (_a, _b) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
    SYM9[3 * _a + _b, _t] = 1.0
    SYM9[3 * _b + _a, _t] = 1.0
#: vec(hat(a)) = HAT9 @ a.
HAT9 = np.zeros((9, 3))
for (_r, _c, _k), _s in zip(
    ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)),
    (-1.0, 1.0, 1.0, -1.0, -1.0, 1.0),
    strict=True,
):
    HAT9[3 * _r + _c, _k] = _s
_LIFT_G, _LIFT_C0 = lift_rows()


def left_mul(R: Array) -> Array:
    """``L (..., 9, 9)`` with ``vec(R Y) = L vec(Y)`` (row-major vec).

    Examples
    --------
    >>> R, Y = np.arange(9.0).reshape(3, 3), np.eye(3)[::-1]
    >>> bool(np.array_equal(left_mul(R) @ Y.ravel(), (R @ Y).ravel()))
    True
    """
    L = np.einsum("...ab,cd->...acbd", R, np.eye(3))
    return L.reshape(R.shape[:-2] + (9, 9))


def sep_row(c: int | Array) -> int | Array:
    """Row of slot ``c``'s separation constraint (its slack row follows it)."""
    return NC0 + 2 * np.asarray(c) if not isinstance(c, int) else NC0 + 2 * c


@dataclass
class StagePrograms:
    """A batch of agent programs in stage form (module docstring; ``trajopt.solvers.OCPProblem``
    field names and shapes, batch axis first).

    ``x0 (B, 12)``; ``A (B, H, 12, 12)``, ``B (B, H, 12, nu)``, ``b (B, H, 12)``; ``Q (B, H+1,
    12, 12)``, ``q (B, H+1, 12)``; ``R (B, H, nu, nu)``, ``r (B, H, nu)``; ``C (B, H+1, nc,
    12)``, ``D (B, H, nc, nu)``, ``lo, hi (B, H+1, nc)``; ``F0 (B, H, 10)``, ``F (B, H, 10,
    12)`` (stage ``k``'s LMI at index ``k - 1``); ``const (B,)`` the objective's constant;
    ``slots (B,)`` the separation slots each agent uses (``nu = 12 + q``, ``nc = 10 + 2 q``).
    """

    x0: Array
    A: Array
    B: Array
    b: Array
    Q: Array
    q: Array
    R: Array
    r: Array
    C: Array
    D: Array
    lo: Array
    hi: Array
    F0: Array
    F: Array
    const: Array
    slots: NDArray[np.int_]

    @property
    def batch(self) -> int:
        return int(self.x0.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.A.shape[1])

    @property
    def capacity(self) -> int:
        """Separation slots in the padded layout."""
        return int(self.B.shape[-1] - NU0)

    def ocp_fields(self) -> dict[str, Array]:
        """The arrays as ``trajopt.solvers.OCPProblem`` keyword arguments."""
        keys = ("x0", "A", "B", "b", "Q", "q", "R", "r", "C", "D", "lo", "hi", "F0", "F")
        return {k: getattr(self, k) for k in keys}


@dataclass(frozen=True)
class Structure:
    """Structural nonzeros of the agent programs, time-invariant (for a fixed sparsity pattern).

    Masks of one agent with ``q`` slots: ``A (12, 12)``, ``B (12, nu)``, ``C (nc, 12)``,
    ``D (nc, nu)``, ``Q (12, 12)``, ``R (nu, nu)``, ``F (10, 12)``.
    """

    A: NDArray[np.bool_]
    B: NDArray[np.bool_]
    C: NDArray[np.bool_]
    D: NDArray[np.bool_]
    Q: NDArray[np.bool_]
    R: NDArray[np.bool_]
    F: NDArray[np.bool_]


def structure(q: int) -> Structure:
    """The :class:`Structure` of an agent program with ``q`` separation slots."""
    nu, nc = NU0 + q, NC0 + 2 * q
    A = np.zeros((NX, NX), bool)
    A[:9, :9] = True
    A[9:, :] = True
    B = np.zeros((NX, nu), bool)
    B[:9, 3:12] = True
    B[9:, 0:3] = True
    C = np.zeros((nc, NX), bool)
    C[0:3, 9:12] = np.eye(3, dtype=bool)
    C[9, :9] = True
    D = np.zeros((nc, nu), bool)
    D[3:6, 0:3] = np.eye(3, dtype=bool)
    D[6:9, 3:6] = np.eye(3, dtype=bool)
    D[9, 6:9] = True
    for c in range(q):
        C[NC0 + 2 * c, :] = True
        D[NC0 + 2 * c, 0:3] = True
        D[NC0 + 2 * c, NU0 + c] = True
        D[NC0 + 2 * c + 1, NU0 + c] = True
    Qm = np.ones((NX, NX), bool)
    R = np.zeros((nu, nu), bool)
    R[0:3, 0:3] = True
    R[3:6, 3:6] = True
    F = np.zeros((ND, NX), bool)
    F[:, :9] = True
    return Structure(A=A, B=B, C=C, D=D, Q=Qm, R=R, F=F)


# ---------------------------------------------------------------------------- bearing terms
@dataclass
class BearingTerms:
    """The bearing model of every edge touching the owned agents, as quadratics in their states.

    Built once per step from the nominal (:func:`bearing_terms`); each edge ``e = (i, j)`` gives
    the residual ``y_e = r_e - J_e (p_i - p_j) - K_e vec X_i`` (``bearing_model_data``) and the
    linear alignment term of agent i. In the program of its measuring agent i (role "out")
    ``y_e = c_e - D_e x_i`` with ``D_e = [K_e L(Rbar_i), J_e]`` and ``c_e = r_e + J_e p_j``; in
    the program of the measured agent j (role "in") ``D_e = [0, -J_e]`` and ``c_e = r_e - J_e
    p_i - K_e vec X_i``, the other end held at its latest broadcast. ``Q`` (fixed within a step)
    and ``q, const`` (per sweep, :meth:`linear`) follow from ``1/2 |c - D x|^2``.
    """

    H: int
    n_owned: int
    Q: Array  # (n_owned, H, 12, 12), stages 1..H
    lin: Array  # (n_owned, H, 12): alignment term in x coordinates
    out_e: NDArray[np.int_]  # edge rows with an owned head
    in_e: NDArray[np.int_]  # edge rows with an owned tail
    heads: NDArray[np.int_]  # local index of each edge's measuring agent
    tails: NDArray[np.int_]
    J: Array  # (H, m, 3, 3)
    K: Array  # (H, m, 3, 9)
    r: Array  # (H, m, 3)
    D_out: Array  # (H, m_out, 3, 12)
    D_in: Array  # (H, m_in, 3, 12)
    inc_out: sp.csr_matrix  # (n_owned, m_out)
    inc_in: sp.csr_matrix  # (n_owned, m_in)

    def linear(
        self, p_it: Array, X_it: Array, rows: NDArray[np.int_] | None = None
    ) -> tuple[Array, Array]:
        """``q (b, H, 12)`` and ``const (b,)`` of the owned agents ``rows`` (all by default,
        ``b = n_owned``) with the neighbours' iterates ``p_it (H, n_local, 3)``, ``X_it (H,
        n_local, 3, 3)`` held (stages 1..H); only the edges touching ``rows`` are evaluated."""
        H = self.H
        inc_out, inc_in, D_out, D_in = self.inc_out, self.inc_in, self.D_out, self.D_in
        oe, ie = self.out_e, self.in_e
        if rows is not None:
            inc_out, inc_in = inc_out[rows], inc_in[rows]
            eo, ei = np.unique(inc_out.indices), np.unique(inc_in.indices)
            inc_out, inc_in = inc_out[:, eo], inc_in[:, ei]
            oe, ie, D_out, D_in = oe[eo], ie[ei], D_out[:, eo], D_in[:, ei]
        no = inc_out.shape[0]
        c_out = self.r[:, oe] + _mv(self.J[:, oe], p_it[:, self.tails[oe]])
        hi = self.heads[ie]
        c_in = (
            self.r[:, ie]
            - _mv(self.J[:, ie], p_it[:, hi])
            - _mv(self.K[:, ie], X_it[:, hi].reshape(H, -1, 9))
        )
        g_out = np.swapaxes(_mv(np.swapaxes(D_out, -1, -2), c_out), 0, 1)
        g_in = np.swapaxes(_mv(np.swapaxes(D_in, -1, -2), c_in), 0, 1)
        g_out, g_in = g_out.reshape(len(oe), -1), g_in.reshape(len(ie), -1)
        lin = self.lin if rows is None else self.lin[rows]
        q = lin - (inc_out @ g_out + inc_in @ g_in).reshape(no, H, NX)
        cc_out = 0.5 * np.einsum("kea,kea->e", c_out, c_out)
        cc_in = 0.5 * np.einsum("kea,kea->e", c_in, c_in)
        const = inc_out @ cc_out + inc_in @ cc_in
        return q, np.asarray(const, dtype=float).reshape(no)


def _mv(M: Array, x: Array) -> Array:
    """Batched ``M @ x`` over the leading axes."""
    return np.matmul(M, x[..., None])[..., 0]


def _gram(D: Array, p_only: bool = False) -> Array:
    """``D^T D`` per stage and edge of ``D (H, m, 3, 12)``, as ``(m, H, 12, 12)``; with
    ``p_only`` only the position block is nonzero (the measured end's ``D = [0, -J]``)."""
    Dt = np.swapaxes(D, 0, 1)  # (m, H, 3, 12)
    if not p_only:
        return np.matmul(np.swapaxes(Dt, -1, -2), Dt)
    G = np.zeros(Dt.shape[:2] + (NX, NX))
    Jt = Dt[..., 9:]
    G[..., 9:, 9:] = np.matmul(np.swapaxes(Jt, -1, -2), Jt)
    return G


def _incidence(rows: Array, n: int) -> sp.csr_matrix:
    m = len(rows)
    return sp.csr_matrix((np.ones(m), (rows, np.arange(m))), shape=(n, m))


def bearing_terms(
    model: str,
    Pn: Array,
    Rn: Array,
    edges: NDArray[np.int_],
    desired: Array,
    n_owned: int,
    margin: float = 1.0,
) -> BearingTerms:
    """:class:`BearingTerms` of the edges ``(m, 2)`` (local indices; agents ``0..n_owned-1``
    owned, every edge touching one) about the local nominal ``Pn (H+1, n_local, 3)``,
    ``Rn (H+1, n_local, 3, 3)`` (stage 0 the current state); ``margin`` the coupled model's
    alignment margin (:func:`~trajopt.controllers.convex.model.bearing_model_data`)."""
    n_local = Pn.shape[1]
    H = Pn.shape[0] - 1
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    lin_X, J, K, r = bearing_model_data(model, Pn[1:], Rn[1:], edges, desired, n_local, margin)
    heads, tails = edges[:, 0], edges[:, 1]
    out_e = np.flatnonzero(heads < n_owned)
    in_e = np.flatnonzero(tails < n_owned)
    Rk = Rn[1:]  # (H, n_local, 3, 3)
    # K_e L(Rbar_i): (K vec(R M))_s = sum_{a c} K[s, 3a + c] sum_b R_ab M_bc
    Rt = np.swapaxes(Rk[:, heads[out_e]], -1, -2)[:, :, None]  # (H, m, 1, 3, 3)
    KL = np.matmul(Rt, K[:, out_e].reshape(H, -1, 3, 3, 3)).reshape(H, -1, 3, 9)
    D_out = np.concatenate([KL, J[:, out_e]], axis=-1)
    D_in = np.concatenate([np.zeros((H, len(in_e), 3, 9)), -J[:, in_e]], axis=-1)
    inc_out = _incidence(heads[out_e], n_owned)
    inc_in = _incidence(tails[in_e], n_owned)
    G_out = _gram(D_out).reshape(len(out_e), -1)
    G_in = _gram(D_in, p_only=True).reshape(len(in_e), -1)
    Q = (inc_out @ G_out + inc_in @ G_in).reshape(n_owned, H, NX, NX)
    lin = np.zeros((n_owned, H, NX))
    # <lin, vec X> = <lin, L(Rbar) vec M> = <L(Rbar)^T lin, vec M>
    lm = np.matmul(lin_X[:, :n_owned, None, :], left_mul(Rk[:, :n_owned]))[..., 0, :]
    lin[..., :9] = np.swapaxes(lm, 0, 1)
    return BearingTerms(
        H=H,
        n_owned=n_owned,
        Q=Q,
        lin=lin,
        out_e=out_e,
        in_e=in_e,
        heads=heads,
        tails=tails,
        J=J,
        K=K,
        r=r,
        D_out=D_out,
        D_in=D_in,
        inc_out=inc_out,
        inc_in=inc_in,
    )


# ---------------------------------------------------------------------------- programs
@dataclass(frozen=True)
class Limits:
    """The constants of every agent's program: step ``eps``, weights, input bounds, the rotation
    trust row's right-hand side ``cos_floor`` and the exact penalty's price per unit of
    violation relative to a pair's radius (:func:`~trajopt.controllers.convex.model.
    separation_price`). The pairs' radii change per step (:func:`set_slots`)."""

    eps: float
    W1: Array
    W2: Array
    v_max: float
    omega_max: float
    cos_floor: float
    penalty: float


def stage_programs(
    lim: Limits,
    Rn: Array,
    Pn: Array,
    vbar: Array,
    rho: Array,
    bearing: BearingTerms,
    capacity: int,
) -> StagePrograms:
    """The owned agents' programs about their nominal, with ``capacity`` separation slots, all
    unused (:func:`set_slots` fills them; the rows that depend on the neighbours' iterates are
    set per sweep by :func:`set_sweep_data`).

    ``Rn (B, H+1, 3, 3)``, ``Pn (B, H+1, 3)`` the owned agents' nominal (stage 0 the current
    state), ``vbar (B, H, 3)`` its velocities, ``rho (B, H)`` the position trust radii of
    stages 1..H.
    """
    nb, H1 = Pn.shape[:2]
    H = H1 - 1
    nq = int(capacity)
    nu, nc = NU0 + nq, NC0 + 2 * nq
    eps = lim.eps
    Rk, Rk1 = Rn[:, :-1], Rn[:, 1:]
    Qk = np.swapaxes(Rk, -1, -2) @ Rk1  # (B, H, 3, 3)
    Lt = left_mul(np.swapaxes(Qk, -1, -2))
    LH = Lt @ HAT9
    A = np.zeros((nb, H, NX, NX))
    A[..., :9, :9] = LH @ vee_of_rt(Qk)
    A[..., 9:, 9:] = np.eye(3)
    RV = np.einsum("bkac,bkd->bkacd", Rk, vbar).reshape(nb, H, 3, 9)  # (R M vbar)_a
    A[..., 9:, :9] = eps * RV
    Bm = np.zeros((nb, H, NX, nu))
    Bm[..., :9, 3:6] = eps * LH
    Bm[..., :9, 6:12] = Lt @ SYM9
    Bm[..., 9:, 0:3] = eps * Rk
    b = np.zeros((nb, H, NX))
    b[..., :9] = np.einsum("bkij,bkj->bki", LH, vee(Qk))
    Rv = np.einsum("bkac,bkc->bka", Rk, vbar)
    b[..., 9:] = -eps * Rv
    x0 = np.zeros((nb, NX))
    x0[:, :9] = np.eye(3).reshape(9)
    x0[:, 9:] = Pn[:, 0]
    # ---- cost
    Qc = np.zeros((nb, H + 1, NX, NX))
    Qc[:, 1:] = bearing.Q
    R = np.zeros((nb, H, nu, nu))
    R[..., 0:3, 0:3] = lim.W1
    R[..., 3:6, 3:6] = lim.W2
    r = np.zeros((nb, H, nu))
    r[..., NU0:] = lim.penalty
    # ---- rows
    inf = np.inf
    C = np.zeros((nb, H + 1, nc, NX))
    D = np.zeros((nb, H, nc, nu))
    lo = np.full((nb, H + 1, nc), -inf)
    hi = np.full((nb, H + 1, nc), inf)
    C[:, 1:, 0:3, 9:12] = np.eye(3)
    lo[:, 1:, 0:3] = Pn[:, 1:] - rho[:, :, None]
    hi[:, 1:, 0:3] = Pn[:, 1:] + rho[:, :, None]
    D[:, :, 3:6, 0:3] = np.eye(3)
    D[:, :, 6:9, 3:6] = np.eye(3)
    lo[:, :H, 3:6], hi[:, :H, 3:6] = -lim.v_max, lim.v_max
    lo[:, :H, 6:9], hi[:, :H, 6:9] = -lim.omega_max, lim.omega_max
    C[:, :H, 9, :9] = Qk.reshape(nb, H, 9)
    D[:, :, 9, 6:9] = 1.0
    lo[:, :H, 9] = lim.cos_floor + np.trace(Qk, axis1=-2, axis2=-1)
    _empty_slots(D, lo, np.arange(nq), H)
    F0 = np.broadcast_to(_LIFT_C0, (nb, H, ND)).copy()
    F = np.zeros((nb, H, ND, NX))
    F[..., :9] = _LIFT_G @ left_mul(Rk1)
    return StagePrograms(
        x0=x0,
        A=A,
        B=Bm,
        b=b,
        Q=Qc,
        q=np.zeros((nb, H + 1, NX)),
        R=R,
        r=r,
        C=C,
        D=D,
        lo=lo,
        hi=hi,
        F0=F0,
        F=F,
        const=np.zeros(nb),
        slots=np.zeros(nb, dtype=np.int64),
    )


def _empty_slots(D: Array, lo: Array, slots: Array, H: int) -> None:
    """Slots ``slots`` unused: their rows read ``sigma >= 0`` (twice)."""
    rs = NC0 + 2 * np.asarray(slots)
    D[:, :, rs, NU0 + np.asarray(slots)] = 1.0
    D[:, :, rs + 1, NU0 + np.asarray(slots)] = 1.0
    lo[:, :H, rs] = 0.0
    lo[:, :H, rs + 1] = 0.0


def with_capacity(prog: StagePrograms, capacity: int, price: float) -> StagePrograms:
    """``prog`` with at least ``capacity`` separation slots (the new ones unused, their slacks
    priced at ``price`` until :func:`set_slots` prices them)."""
    old = prog.capacity
    if capacity <= old:
        return prog
    add = capacity - old
    H = prog.horizon

    def pad(a: Array, axes: dict[int, int], value: float = 0.0) -> Array:
        width = [(0, 0)] * a.ndim
        for ax, w in axes.items():
            width[ax] = (0, w)
        return np.pad(a, width, constant_values=value)

    r = pad(prog.r, {2: add}, price)
    new = StagePrograms(
        x0=prog.x0, A=prog.A, B=pad(prog.B, {3: add}), b=prog.b, Q=prog.Q, q=prog.q,
        R=pad(prog.R, {2: add, 3: add}), r=r, C=pad(prog.C, {2: 2 * add}),
        D=pad(prog.D, {2: 2 * add, 3: add}), lo=pad(prog.lo, {2: 2 * add}, -np.inf),
        hi=pad(prog.hi, {2: 2 * add}, np.inf), F0=prog.F0, F=prog.F, const=prog.const,
        slots=prog.slots,
    )  # fmt: skip
    _empty_slots(new.D, new.lo, np.arange(old, capacity), H)
    return new


def set_slots(
    prog: StagePrograms,
    lim: Limits,
    Rn: Array,
    vbar: Array,
    rows: NDArray[np.int_],
    slot_dirs: Array,
    slot_used: NDArray[np.bool_],
    slot_radius: Array,
) -> None:
    """Write the separation slots of the agents ``rows`` (in place): ``slot_dirs (b, q, H, 3)``
    the direction of each slot's row at stage ``k + 1`` (the pair's nominal direction at stage
    k), ``slot_used (b, q)`` (used slots first; ``q`` the program's capacity), ``slot_radius
    (b, q)`` the pair's radius ``r_ij`` of this step, which prices its slack. The rows' lower
    bounds depend on the partners' iterates (:func:`set_sweep_data`)."""
    rows = np.asarray(rows, dtype=np.int64)
    nq = prog.capacity
    if not len(rows) or not nq:
        return
    H = prog.horizon
    g = np.swapaxes(slot_dirs, 1, 2) * slot_used[:, None, :, None]  # (b, H, q, 3)
    gR = np.einsum("bkqa,bkac->bkqc", g, Rn[rows, :-1])  # g' Rbar_k
    rs = NC0 + 2 * np.arange(nq)
    Cs = prog.C[rows, :H]  # copies (fancy indexing), written back
    Cs[:, :, rs, 9:12] = g
    RV = np.einsum("bkqc,bkd->bkqcd", gR, vbar[rows]).reshape(len(rows), H, nq, 9)
    Cs[:, :, rs, :9] = lim.eps * RV
    prog.C[rows, :H] = Cs
    Ds = prog.D[rows]
    Ds[:, :, rs, 0:3] = lim.eps * gR
    prog.D[rows] = Ds
    price = np.where(slot_used, separation_price(lim.penalty, slot_radius), lim.penalty)
    prog.r[rows, :, NU0:] = price[:, None, :]
    prog.slots[rows] = slot_used.sum(axis=1)


def set_sweep_data(
    prog: StagePrograms,
    lim: Limits,
    Rn: Array,
    vbar: Array,
    bearing: BearingTerms,
    slot_dirs: Array,
    slot_used: NDArray[np.bool_],
    slot_partner: NDArray[np.int_],
    slot_radius: Array,
    p_it: Array,
    X_it: Array,
    rows: NDArray[np.int_] | None = None,
) -> None:
    """Write the data that depend on the neighbours' iterates into ``prog`` (in place): the
    linear cost and constant of the bearing terms and the separation rows' lower bounds
    ``r_ij + g'p_j(k+1) + eps g'Rbar_k vbar_k`` (``slot_radius (B, q)``: ``r_ij``).

    ``p_it (H, n_local, 3)``, ``X_it (H, n_local, 3, 3)``: the local agents' iterates (stages
    1..H); ``slot_partner (B, q)`` local indices (any value where unused). Only the programs
    ``rows`` are written (all by default): the agents about to solve.
    """
    sel = slice(None) if rows is None else np.asarray(rows, dtype=np.int64)
    q, const = bearing.linear(p_it, X_it, None if rows is None else sel)
    prog.q[sel, 1:] = q
    prog.const[sel] = const
    nq = slot_dirs.shape[1]
    if not nq:
        return
    H = prog.horizon
    g = np.swapaxes(slot_dirs[sel], 1, 2)  # (b, H, q, 3)
    pj = np.swapaxes(p_it[:, slot_partner[sel]], 0, 1)  # (b, H, q, 3): partner at stage k + 1
    gRv = np.einsum("bkqa,bkac,bkc->bkq", g, Rn[sel, :-1], vbar[sel])
    low = slot_radius[sel][:, None, :] + np.einsum("bkqa,bkqa->bkq", g, pj) + lim.eps * gRv
    rs = NC0 + 2 * np.arange(nq)
    lo = prog.lo[sel]
    lo[:, :H, rs] = np.where(slot_used[sel][:, None, :], low, 0.0)
    prog.lo[sel] = lo


# ---------------------------------------------------------------------------- points
def to_stage(
    Rn: Array, X: Array, v: Array, w: Array, p: Array, sigma: Array | None = None
) -> tuple[Array, Array]:
    """Stage coordinates ``x (B, H+1, 12)``, ``u (B, H, nu)`` of agent plans ``X (B, H, 3, 3)``,
    ``v, w, p (B, H, 3)`` (stages 1..H) about the nominal attitudes ``Rn (B, H+1, 3, 3)``;
    ``sigma (B, H, q)`` the slacks (zero if omitted). ``x_0`` is ``(vec I, nan)``: the caller
    sets the current position."""
    nb, H = X.shape[:2]
    nq = 0 if sigma is None else sigma.shape[-1]
    x = np.zeros((nb, H + 1, NX))
    x[:, 0, :9] = np.eye(3).reshape(9)
    x[:, 0, 9:] = np.nan
    M = np.swapaxes(Rn[:, 1:], -1, -2) @ X
    x[:, 1:, :9] = M.reshape(nb, H, 9)
    x[:, 1:, 9:] = p
    N = np.swapaxes(Rn[:, :-1], -1, -2) @ X  # N_k = Rbar_k^T X_{k+1}
    S = 0.5 * (N + np.swapaxes(N, -1, -2))
    u = np.zeros((nb, H, NU0 + nq))
    u[..., 0:3] = v
    u[..., 3:6] = w
    u[..., 6:12] = S[..., [0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]]
    if nq:
        u[..., NU0:] = sigma
    return x, u


def from_stage(Rn: Array, x: Array, u: Array) -> tuple[Array, Array, Array, Array]:
    """Plans ``X (B, H, 3, 3)``, ``v, w, p (B, H, 3)`` (stages 1..H) of stage coordinates."""
    nb, H1 = x.shape[:2]
    M = x[:, 1:, :9].reshape(nb, H1 - 1, 3, 3)
    X = Rn[:, 1:] @ M
    return X, u[..., 0:3].copy(), u[..., 3:6].copy(), x[:, 1:, 9:].copy()


def least_slacks(prog: StagePrograms, x: Array, u: Array) -> Array:
    """``u`` with every slack set to the least value its separation row and ``sigma >= 0``
    allow (the exact penalty's value at the other variables)."""
    nq = prog.capacity
    u = u.copy()
    if not nq:
        return u
    H = prog.horizon
    rs = NC0 + 2 * np.arange(nq)
    u[..., NU0:] = 0.0
    row = np.einsum("bkij,bkj->bki", prog.C[:, :H, rs], x[:, :H]) + np.einsum(
        "bkij,bkj->bki", prog.D[:, :, rs], u
    )
    u[..., NU0:] = np.maximum(prog.lo[:, :H, rs] - row, 0.0)
    return u


def stage_objective(prog: StagePrograms, x: Array, u: Array) -> Array:
    """Objective of each program at ``x (B, H+1, 12)``, ``u (B, H, nu)`` (stage 0 included)."""
    xq = np.einsum("bki,bkij,bkj->b", x, prog.Q, x)
    uq = np.einsum("bki,bkij,bkj->b", u, prog.R, u)
    return (
        0.5 * (xq + uq)
        + np.einsum("bki,bki->b", prog.q, x)
        + np.einsum("bki,bki->b", prog.r, u)
        + prog.const
    )


def row_values(C: Array, D: Array, x: Array, u: Array) -> Array:
    """The stage rows ``C_k x_k + D_k u_k`` ``(B, H+1, nc)`` of stage points ``x (B, H+1, 12)``,
    ``u (B, H, nu)`` (``C (B, H+1, nc, 12)``, ``D (B, H, nc, nu)``; stage H has no input)."""
    row = np.einsum("bkij,bkj->bki", C, x)
    row[:, :-1] += np.einsum("bkij,bkj->bki", D, u)
    return row


def stage_violations(prog: StagePrograms, x: Array, u: Array) -> dict[str, Array]:
    """Largest violation per program of the dynamics, the rows and the LMIs (``(B,)`` each)."""
    dyn = (
        x[:, 1:]
        - np.einsum("bkij,bkj->bki", prog.A, x[:, :-1])
        - np.einsum("bkij,bkj->bki", prog.B, u)
        - prog.b
    )
    row = row_values(prog.C, prog.D, x, u)
    with np.errstate(invalid="ignore"):
        rv = np.maximum(np.nan_to_num(prog.lo - row, nan=0.0, neginf=0.0), 0.0)
        rv = np.maximum(rv, np.maximum(np.nan_to_num(row - prog.hi, nan=0.0, neginf=0.0), 0.0))
    s = prog.F0 + np.einsum("bkti,bki->bkt", prog.F, x[:, 1:])
    order = [(r, c) for c in range(4) for r in range(c + 1)]
    Smat = np.zeros(s.shape[:-1] + (4, 4))
    for t, (rr, cc) in enumerate(order):
        val = s[..., t] if rr == cc else s[..., t] / np.sqrt(2.0)
        Smat[..., rr, cc] = val
        Smat[..., cc, rr] = val
    lam = np.linalg.eigvalsh(Smat)[..., 0]
    return {
        "dynamics": np.abs(dyn).max(axis=(1, 2)),
        "rows": rv.max(axis=(1, 2)),
        "psd": np.maximum(-lam, 0.0).max(axis=1),
    }


__all__ = [
    "HAT9",
    "NC0",
    "ND",
    "NU0",
    "NX",
    "SYM9",
    "BearingTerms",
    "Limits",
    "StagePrograms",
    "Structure",
    "bearing_terms",
    "from_stage",
    "least_slacks",
    "left_mul",
    "sep_row",
    "set_slots",
    "row_values",
    "set_sweep_data",
    "stage_objective",
    "stage_programs",
    "stage_violations",
    "structure",
    "to_stage",
    "with_capacity",
]
