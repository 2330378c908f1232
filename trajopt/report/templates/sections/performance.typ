// Section "Performance": the benchmark of trajopt.bench. Measurements of earlier runs and why
// the targets are missed are in docs/performance.md; this page shows this code's numbers.
#import "../blocks.typ": data-figure, data-table, findings

#let performance(s) = {
  let d = s.data
  findings(s.findings)
  [
    #d.source Machine: #d.machine. Timings on a shared machine are upper bounds of what an idle
    one gives; ratios of methods timed in one process on the same states carry over better.

    The fast backend (`ConvexMPC(backend="fast")`) solves the same program as the cvxpy
    reference, assembled once in Clarabel's standard form with a fixed sparsity pattern; each
    step refills the numbers and calls Clarabel's in-place data update. Both backends use the
    same Clarabel settings, retries and fallback. A step is a full interior-point solve, each
    iteration dominated by one sparse $L D L^top$ factorisation of the KKT system.
  ]
  if d.mpc != none {
    data-table(s.tables.mpc_step)
    [
      IpoptMPC's time varies most with the state (its first steps, with large motions, need
      the most iterations), so its median and ratio depend on how many states are timed: the
      full benchmark times #d.mpc.states states, a quick one #d.mpc.quick_states.
    ]
    parbreak()
    let k = d.mpc.kkt
    if k != none [
      *What the factorisations cost* (`trajopt.bench.kkt_work`; counted, not a bound): the KKT
      system of this step has order #k.dim; under QDLDL's AMD ordering its factor has #k.nnz_L
      entries below the diagonal (largest column #k.largest) and one factorisation takes
      #k.madds multiply-adds. A step does #k.count of them (median iterations + 1): #k.qdldl at
      the `qdldl` package's measured rate (#k.qdldl_rate per second), an estimate of
      Clarabel's share of the #k.step step, and #k.peak at one core's dense matrix-product rate
      (#k.peak_rate per second), an optimistic price.
    ]
  } else [
    The MPC step comparison was not run: `mpc` is not among the report's controllers.
  ]
  parbreak()
  [*Batched attitude relaxation* (Lemma 1): #d.attitude]
  data-table(s.tables.scaling)
  data-figure(s.figures.scaling)
  [
    Why the targets are missed where they are: each interior-point iteration factorises the KKT
    system, whose fill is set by the coupling inside a stage (the bearing rows tie each edge's
    two positions to the measuring agent's lifted attitude) and along the horizon; on a 3-D
    neighbourhood graph the separators grow like a power of $N H$, so the work of one
    factorisation grows faster than linearly (its fitted exponent is in the scaling table's
    caption), and the step time follows it once the factorisation dominates. Measurements
    behind this, and what was tried, are in docs/performance.md.
  ]
}
