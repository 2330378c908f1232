"""DecentralizedMPC on a Dask cluster: the partitions run as actors on two worker processes,
exchange only their boundary agents' messages, and reproduce the in-process run."""

from __future__ import annotations

import numpy as np
import pytest

from trajopt import scenario as S
from trajopt.controllers import DecentralizedMPC
from trajopt.simulate import simulate


@pytest.fixture(scope="module")
def client():
    pytest.importorskip("distributed")
    from distributed import Client, LocalCluster

    with (
        LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=":0",
        ) as cluster,
        Client(cluster) as c,
    ):
        yield c


@pytest.mark.parametrize("coordination", ["jacobi", "gauss-seidel"])
def test_two_workers_reproduce_the_in_process_run(client, coordination):
    """Same trajectory (to 1e-10; in fact bitwise) as the in-process run with the same
    partitions and as the single-group run, and the same per-step records."""
    sc = S.random_rigid(7, seed=0)
    kw = dict(horizon=2, sweeps=2, coordination=coordination, partitions=2)
    local = simulate(sc, DecentralizedMPC(**kw), steps=4)
    single = simulate(sc, DecentralizedMPC(**{**kw, "partitions": 1}), steps=4)
    c = DecentralizedMPC(**kw, client=client)
    dist = simulate(sc, c, steps=4)
    assert list(dist.status) == ["optimal"] * 4
    for ref in (local, single):
        np.testing.assert_allclose(dist.positions, ref.positions, rtol=0, atol=1e-10)
        np.testing.assert_allclose(dist.rotations, ref.rotations, rtol=0, atol=1e-10)
        np.testing.assert_allclose(dist.v, ref.v, rtol=0, atol=1e-10)
    for a, b in zip(dist.info, local.info, strict=True):
        assert a["agent_statuses"] == b["agent_statuses"]
        assert a["guarded_pairs"] == b["guarded_pairs"]
    # each actor heard only agents of the other partition that neighbour its own
    parts = c.parts
    for ids, halo in zip(parts, c.last_step["halos"], strict=True):
        assert not set(halo.tolist()) & set(ids.tolist())
        e = np.asarray(sc.edges)
        pairs = c.last_step["pairs"]
        links = np.concatenate([e, e[:, ::-1], pairs, pairs[:, ::-1]])
        heard = set(links[np.isin(links[:, 0], ids), 1].tolist()) - set(ids.tolist())
        assert set(halo.tolist()) == heard
