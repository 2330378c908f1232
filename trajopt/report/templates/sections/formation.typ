// Section "Formation control (paper Figs. 1-4)": the kinematics, the cost, the paper's law and
// every controller in closed loop on paper() and paper_rigid().
#import "../blocks.typ": data-figure, data-table, findings, paper-eq

#let formation(s) = {
  let d = s.data
  findings(s.findings)
  [
    Each agent is a rigid body with body-frame inputs $v_i, omega_i$ (eq. (1)); every controller
    runs in closed loop on the exact discretisation with the inputs held over a step of length
    $epsilon$:
    #paper-eq("1", $ dot(R)_i = R_i hat(omega)_i, quad dot(p)_i = R_i v_i
      quad arrow.r.double quad R_i (k+1) = R_i (k) exp(epsilon hat(omega)_i (k)), quad
      p_i (k+1) = p_i (k) + epsilon R_i (k) v_i (k). $)
    The bearing error and the cost of a step are
    #paper-eq("7", $ phi = 1/2 sum_((i, j) in cal(E)) norm(b^*_(i j) - b_(i j))^2, $)
    #paper-eq("17", $ phi + 1/2 chevron.l W^1 v, v chevron.r + 1/2 chevron.l W^2 omega, omega chevron.r. $)
    The paper's control law (Section IV) is, as printed,
    #paper-eq("19", $ max_(v_i, Omega_i) quad & sum_((i, j) in cal(E))
      chevron.l cal(A)^dagger (overline(p)_(i j) b^*_(i j)), Z_i chevron.r
      + 1/2 chevron.l tilde(W)^1 xi_i, xi_i chevron.r
      + 1/2 chevron.l tilde(W)^2 Omega_i, Omega_i chevron.r \
      "s.t." quad & Z_i succ.eq 0, quad "tr" Z_i = 1, \
      & Z_i (k+1) = Z_i (k) + epsilon Omega_i (k), quad
        X_i (k+1) = X_i (k) + epsilon xi_i (k) Z_i (k) $)
    with $Omega_i = cal(A)^dagger (hat(omega)_i)$, $xi_i = cal(A)^dagger (v_i)$,
    $X_i = cal(A)^dagger (p_i)$. Read literally it is ill posed (the energy enters a maximisation
    with $+$; $cal(A)^dagger$ of a vector is undefined; the hard linearised step is infeasible
    for every $omega != 0$; $v = 0$ is always optimal). Our faithful reading, `greedy`, solves one
    convex program per step over all agents: the lifted alignment $chevron.l C_i, X_i chevron.r$
    with $X_i = cal(A)(Z_i)$ under the LMI, *minus* the energy, the first-order body-frame step
    $R (I + epsilon hat(omega))$ imposed on its tangent part, and a Gauss-Newton bearing model
    for $v$ (docs/formulation.md, section 9; the errata section lists every deviation).

    Controllers: `greedy` = that reading of eq. (19); `mpc` = ConvexMPC, the same relaxation
    over $H$ stages; `ipopt` = the nonconvex MPC on $S O(3)$ by CasADi and IPOPT; `gradient` =
    gradient descent on $phi$; `lqr` = LQR on the bearing dynamics linearised at the target.
    $H = #d.horizon$, at most #d.steps steps per run#d.stop. The paper gives no positions,
    step, weights or horizon: the choices of `trajopt.scenario.paper()` are used. A controller
    that is missing or fails to build is listed with its reason; a failed solve is counted and
    the plant gets zero input that step. Energy and total cost are $epsilon$ times the sums over
    the run of the energy and of the whole cost of eq. (17); the shape residual is the RMS
    distance of the final to the desired positions after the best similarity transform, over
    the RMS radius of the desired formation (bearings cannot see translation, scale or a global
    rotation).
  ]
  for sc in d.scenarios {
    heading(level: 2)[Scenario #raw(sc.call) (#sc.m edges, #if sc.rigid [rigid] else [NOT rigid])]
    [#sc.setup]
    data-table(s.tables.at(sc.table))
    for k in sc.figures { data-figure(s.figures.at(k)) }
  }
}
