"""DecentralizedMPC on a Dask cluster: the partitions run as actors on two worker processes,
exchange only their boundary agents' messages, and reproduce the in-process run.

The reference runs are made in a fresh process, like the workers: numba's kernels compiled in a
process (a cold cache) and the same kernels loaded from its on-disk cache differ in the last bits,
which four closed-loop steps amplify to a few 1e-10 (measured: 1.3e-10 and 4.5e-10). Warming the
cache first gives every process the same machine code, which is what "the same trajectory"
can mean."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from trajopt import scenario as S
from trajopt.controllers import DecentralizedMPC
from trajopt.simulate import simulate

#: Runs one DecentralizedMPC closed loop in a fresh process and prints what the test compares.
_REFERENCE = """
import json, sys
from trajopt import scenario as S
from trajopt.controllers import DecentralizedMPC
from trajopt.simulate import simulate
kw = json.loads(sys.argv[1])
tr = simulate(S.random_rigid(7, seed=0), DecentralizedMPC(**kw), steps=4)
print(json.dumps({"positions": tr.positions.tolist(), "rotations": tr.rotations.tolist(),
                  "v": tr.v.tolist(), "status": list(tr.status),
                  "agent_statuses": [i["agent_statuses"] for i in tr.info],
                  "guarded_pairs": [i["guarded_pairs"] for i in tr.info]}))
"""


def _fresh_run(**kw) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", _REFERENCE, json.dumps(kw)],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.splitlines()[-1])


@pytest.fixture(scope="module")
def client():
    pytest.importorskip("distributed")
    from distributed import Client, LocalCluster

    _fresh_run(horizon=2, sweeps=1, partitions=1)  # compiles the kernels into numba's cache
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
    local = _fresh_run(**kw)
    single = _fresh_run(**{**kw, "partitions": 1})
    c = DecentralizedMPC(**kw, client=client)
    dist = simulate(sc, c, steps=4)
    assert list(dist.status) == ["optimal"] * 4 == local["status"]
    for ref in (local, single):
        np.testing.assert_allclose(dist.positions, ref["positions"], rtol=0, atol=1e-10)
        np.testing.assert_allclose(dist.rotations, ref["rotations"], rtol=0, atol=1e-10)
        np.testing.assert_allclose(dist.v, ref["v"], rtol=0, atol=1e-10)
    for k, a in enumerate(dist.info):
        assert json.loads(json.dumps(a["agent_statuses"])) == local["agent_statuses"][k]
        assert json.loads(json.dumps(a["guarded_pairs"])) == local["guarded_pairs"][k]
    # each actor heard only agents of the other partition that neighbour its own
    parts = c.parts
    for ids, halo in zip(parts, c.last_step["halos"], strict=True):
        assert not set(halo.tolist()) & set(ids.tolist())
        e = np.asarray(sc.edges)
        pairs = c.last_step["pairs"]
        links = np.concatenate([e, e[:, ::-1], pairs, pairs[:, ::-1]])
        heard = set(links[np.isin(links[:, 0], ids), 1].tolist()) - set(ids.tolist())
        assert set(halo.tolist()) == heard
