"""The decentralized MPC beyond one machine: agent groups as Dask actors.

Each partition of the team (:func:`~.mpc.partition_agents`) lives as an
:class:`~.group.AgentGroup` actor on a ``dask.distributed`` worker, with its agents' plans and
solvers; per step and per sweep the controller sends each actor only the messages of its halo
(the neighbours of its agents in other partitions) and receives only the iterates of its
boundary agents (those in other partitions' halos). The computation is the in-process one, group
by group, so a run on a cluster reproduces the in-process run with the same ``partitions``
(``tests/test_decentralized_dask.py``).

Start a scheduler and single-threaded workers (``docs/performance.md``, "The decentralized
convex MPC"), then::

    from dask.distributed import Client
    from trajopt.controllers import DecentralizedMPC
    client = Client("tcp://scheduler:8786")          # or Client(LocalCluster(n_workers=2))
    controller = DecentralizedMPC(horizon=10, partitions=len(client.nthreads()), client=client)
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from trajopt.controllers.decentralized.group import AgentGroup, TeamSpec
from trajopt.errors import InputError


def start_groups(
    client: Any, spec: TeamSpec, parts: Sequence[Any], solver: str, settings: dict
) -> list[Any]:
    """One :class:`~.group.AgentGroup` actor per partition, spread over the client's workers
    round-robin (partition ``k`` on worker ``k mod workers``)."""
    workers = sorted(client.scheduler_info()["workers"])
    if not workers:
        raise InputError("the Dask client has no workers")
    futures = [
        client.submit(
            AgentGroup,
            spec,
            ids,
            solver,
            settings,
            actor=True,
            workers=[workers[k % len(workers)]],
            allow_other_workers=False,
            pure=False,
        )
        for k, ids in enumerate(parts)
    ]
    return [f.result() for f in futures]


def call_all(actors: Sequence[Any], method: str, args: list[tuple], kwargs: list[dict]) -> list:
    """Call ``method`` on every actor at once and wait for all results (in order)."""
    futures = [getattr(a, method)(*x, **k) for a, x, k in zip(actors, args, kwargs, strict=True)]
    return [f.result() for f in futures]


__all__ = ["call_all", "start_groups"]
