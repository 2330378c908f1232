"""Steps to 1e-6 of mc7_scp3.py's runs and of the default ConvexMPC against IpoptMPC at H = 10, from
the 7-agent Monte Carlo's stored runs (make monte-carlo-7)."""

import json
import statistics as st

base = "reports/studies/monte-carlo-7/full/runs/"


def steps(c, s):
    d = json.load(open(f"{base}random-rigid-7__s{s}__{c}__H10.json"))
    return d.get("steps_to_1e_6")


rows = [json.loads(l) for l in open("benchmarks/results/slow_tails/mc7-h10-scp3.jsonl")]
r_scp, r_def = [], []
for r in rows:
    ip, m = steps("ipopt", r["seed"]), steps("mpc", r["seed"])
    r_scp.append(r["steps_to_1e_6"] / ip)
    r_def.append(m / ip)
print(
    len(rows),
    f"targets; scp3/ipopt median {st.median(r_scp):.2f} max {max(r_scp):.2f}; default/ipopt median {st.median(r_def):.2f} max {max(r_def):.2f}",
    "all reached:",
    all(r["steps_to_1e_6"] for r in rows),
    "nonopt",
    sum(r["nonopt"] for r in rows),
    "median wall {:.1f} s".format(st.median(r["wall"] for r in rows)),
)
