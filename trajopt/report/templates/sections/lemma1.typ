// Section "Lemma 1": the attitude relaxation of eqs. (11)-(16) and its Corollary.
#import "../blocks.typ": data-figure, data-table, findings, paper-eq

#let lemma1(s) = {
  let d = s.data
  findings(s.findings)
  [
    With the positions fixed, the attitude part of the bearing error of agent $i$ is linear in
    $R_i$: $1/2 norm(b^*_(i j) - R_i^top overline(p)_(i j))^2
    = 1 - chevron.l overline(p)_(i j) b^(* top)_(i j), R_i chevron.r$ (eq. (10), corrected),
    so minimising it is Wahba's problem $max_(R in S O(3)) chevron.l C, R chevron.r$ with
    $C = sum_j overline(p)_(i j) b^(* top)_(i j)$ (eq. (11)). Relaxed to $"conv"(S O(3))$ and
    written in the lift (eq. (28)), it becomes the linear semidefinite program
    #paper-eq("16", $ max_(Z) chevron.l cal(A)^dagger (C), Z chevron.r quad
      "s.t." quad Z succ.eq 0, quad "tr" Z = 1. $)
    *Lemma 1*: the optimum is $lambda_max (cal(A)^dagger (C))$, attained at $Z^* = eta eta^top$
    for a unit top eigenvector $eta$, and $R^* = cal(A)(Z^*) in S O(3)$: the relaxation is
    exact. *Corollary*: $Z^*$ is the unique solution if and only if $lambda_max$ is simple.

    We solve each of #d.instances random instances (half Gaussian $C$, half costs of eq. (11)
    from 2 to 4 noisy bearings) twice: the SDP by cvxpy and Clarabel
    (`maximize_alignment(C, method="sdp")`) and the eigenvector (`method="eig"`); the SVD
    Procrustes solution $U "diag"(1, 1, det U V^top) V^top$ is a third, independent oracle.
    Rotations are compared only where the optimum is unique (#d.unique instances). Times are
    wall times of single calls after one warm-up solve that compiles the cvxpy problem.
  ]
  data-table(s.tables.summary)
  data-figure(s.figures.gaps)
  heading(level: 2)[The degenerate case $C = -I$]
  [
    With $C = -I$, $chevron.l -I, R chevron.r = -"tr" R$ is largest ($= 1$) at every rotation
    by $pi$: the top eigenvalue of $cal(A)^dagger (-I)$ is three-fold (eigenvalues
    #d.eigenvalues), the Corollary's test fails, and the interior-point solver returns a
    $Z$ of rank #d.sdp_rank (the analytic centre of the optimal face). Both methods still
    return a rotation by $pi$.
  ]
  data-table(s.tables.degenerate)
}
