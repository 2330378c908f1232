// Section "Scale": the centralized and the decentralized convex MPC against the team size, from
// the benchmark's JSON (trajopt.report.sections.scale). Measurements of earlier runs, where the
// time goes and how to start the distributed run are in docs/performance.md.
#import "../blocks.typ": data-figure, data-table, findings

#let scale(s) = {
  let d = s.data
  findings(s.findings)
  [
    #d.source Load average before the run #d.load (1, 5, 15 min); timings on a shared machine
    are upper bounds of what an idle one gives.

    ConvexMPC solves one program for the whole team per step. DecentralizedMPC gives every
    agent ConvexMPC's step program restricted to its own variables, with every term that
    involves it and its neighbours' variables held at their latest messages, and coordinates
    the agents by Gauss-Seidel rounds over the colour classes of the coupling graph (sweeps:
    #d.sweeps); its agent programs are solved in one batch per round, without a loop over
    agents doing per-agent work in Python.
  ]
  if s.figure_keys.contains("scale_steps") {
    data-figure(s.figures.scale_steps)
    [
      Fitted at H = #d.horizon: ConvexMPC #d.central_fit, DecentralizedMPC #d.decentralized_fit.
      One agent's program at 7 agents solved alone (a batch of one, as on the agent's own
      computer) took #d.agent (median) beside #d.central_step for the centralized step of the
      same run; inside the controller, which solves the agents of a round in one batched call,
      an agent's amortised share of a call was #d.agent_share (the call's time over the
      #d.agent_batch problems it solved together), which is not one agent's solve. A team step here runs every agent's solves in this
      process (one batch per coordination round); on a cluster the partitions' solves run in
      parallel, so the solve time of a team step divides by the number of workers' cores, less
      the messages (docs/performance.md).
    ]
  } else [
    The decentralized benchmark was not part of this benchmark result.
  ]
  if s.table_keys.contains("convergence") { data-table(s.tables.convergence) }
}
