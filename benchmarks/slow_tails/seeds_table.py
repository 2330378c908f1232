import json
import statistics

B = [json.loads(l) for l in open("benchmarks/results/slow_tails/B.jsonl")]
F = [json.loads(l) for l in open("benchmarks/results/slow_tails/F.jsonl")]
bm = {(r["scenario"], r["H"]): r for r in B if r["controller"] == "mpc" and r["opts"] == {}}
bi = {(r["scenario"], r["H"]): r for r in B if r["controller"] == "ipopt" and r["opts"] == {}}
am = {(r["scenario"], r["H"]): r for r in F if r["controller"] == "mpc" and r["opts"] == {}}
order = [f"random_rigid:7:{s}" for s in range(12)] + ["paper_rigid:0"]


def f(x):
    return "-" if x is None else str(x)


def g(x):
    return "-" if x is None else f"{x:.2f}"


print("Steps to bearing error 1e-6 (stop at 1e-8, budget 300), default options, 2 loaded cores.")
print(
    "before = branch ctrl at 07787ba (phase B), after = phase C (alignment margin 0.05, trust growth 1,"
)
print(
    "objective without its constant, 1 SCP iteration per step). IPOPT: IpoptMPC, same horizon, same (H)."
)
print("rate = median phi(k+1)/phi(k) over 1e-9 < phi < 1e-3 (Trajectory.local_rate).")
for H in (5, 10):
    print(f"\nH = {H}")
    print(
        "| target | ConvexMPC before | ConvexMPC after | IPOPT | after / IPOPT | rate before | rate after | rate IPOPT | closest pair / d0 (after) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    ra, rb = [], []
    for s in order:
        a, c, d = bm[(s, H)], am[(s, H)], bi[(s, H)]
        ratio = c["k6"] / d["k6"] if c["k6"] and d["k6"] else None
        if ratio:
            ra.append(ratio)
        if a["k6"] and d["k6"]:
            rb.append(a["k6"] / d["k6"])
        name = (
            s.replace("random_rigid:7:", "random_rigid(7, ").replace(
                "paper_rigid:0", "paper_rigid(0"
            )
            + ")"
        )
        print(
            f"| {name} | {f(a['k6'])} | {f(c['k6'])} | {f(d['k6'])} | {g(ratio)} | {g(a['rate'])} | {g(c['rate'])} | {g(d['rate'])} | {c['dmin_rel']:.3f} |"
        )
    r7a = [am[(s, H)]["k6"] / bi[(s, H)]["k6"] for s in order[:12]]
    r7b = [bm[(s, H)]["k6"] / bi[(s, H)]["k6"] for s in order[:12]]
    print(
        f"random_rigid(7, 0..11): after/IPOPT median {statistics.median(r7a):.2f}, max {max(r7a):.2f}; "
        f"before/IPOPT median {statistics.median(r7b):.2f}, max {max(r7b):.2f}"
    )
    cc = [am[(s, H)] for s in order]
    print(
        "after: every run converged:",
        all(r["stop"] == "converged" for r in cc),
        "; non-optimal steps",
        sum(r["nonopt"] for r in cc),
        "; steps with a retry",
        sum(r["retried"] for r in cc),
        "of",
        sum(r["n"] for r in cc),
        f"; largest so3_distance {max(r['so3max'] for r in cc):.1e} (transit), below phi 1e-3 {max(r['so3tail'] or 0 for r in cc):.1e}",
    )
