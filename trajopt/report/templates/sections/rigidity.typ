// Section "Bearing rigidity": Definition 1 and the rigidity matrix of eq. (5).
#import "../blocks.typ": data-figure, data-table, findings, paper-eq

#let rigidity(s) = {
  let d = s.data
  findings(s.findings)
  [
    Agent $i$ measures the bearing of agent $j$ in its own body frame,
    #paper-eq("2", $ b_(i j) = R_i^top (p_i - p_j) / norm(p_i - p_j) = R_i^top overline(p)_(i j), $)
    and the $m$ measured bearings stack into $b_cal(G)(chi) in RR^(3 m)$ (eq. (3)). The rigidity
    matrix is its Jacobian, $B_cal(G)(chi) = nabla_chi b_cal(G)(chi) in RR^(3 m times 6 n)$
    (eq. (5), `trajopt.formation.rigidity_matrix`, rotations perturbed in the body frame,
    $R_i exp(hat(delta theta)_i)$). Seven motions never change a bearing: three translations,
    one scaling and three coordinated rotations (positions about the centroid, every body with
    them). So the framework is infinitesimally bearing rigid iff
    $ "rank" B_cal(G)(chi) = 6 n - 7 $
    (Michieletto, Cenedese and Franchi, CDC 2016). Each directed edge adds at most 2 to the rank,
    and each agent needs at least two non-parallel measured bearings. We keep the paper's sign
    $p_i - p_j$ (most of the literature uses $p_j - p_i$; the ranks are the same).
  ]
  data-table(s.tables.rigidity)
  data-figure(s.figures.singular_values)
  heading(level: 2)[Why the paper's example "reaches the target formation with different scale"]
  [
    The paper's graph has #d.m edges (1-2, 2-3, 3-4, 1-5, 5-6, 6-7), each measured by its first
    agent: rank #d.rank $= 2 m$ of the #d.required needed. The bearings fix the direction of
    every edge but not its length, and the graph is a tree, so each edge can change its length
    on its own; agents #d.silent have fewer than two non-parallel measured bearings, so their
    attitudes are not fully determined either.
    Doubling the branch 1-5-6-7 about agent 1 (agents 5, 6, 7 moved, directions kept) gives
    bearing error #d.error yet a shape residual of #d.residual after the best similarity
    alignment: a different formation with exactly the desired bearings. `paper_rigid()` adds
    every reverse edge and four cross pairs (#d.rigid_m edges, rank #d.rigid_rank), so its
    target is unique up to the trivial motions. Both are used in the next section.
  ]
  data-figure(s.figures.branch_doubled)
}
