"""How OpenMP's wait policy and the thread count change a step's time, on a quiet machine and with one core busy.

Usage: python benchmarks/wait_policy.py [--sizes 400,1024,10000,100000] [--rounds 3] [--policies default,PASSIVE]

Each round runs, for each policy in turn (the order alternating), one fresh process per policy that times
`Simulation.step(10)` calls at each size on numba's whole pool, on one thread and as the lab chooses
(sim.thread_choice: "lab"; the three in turn in 8 blocks, after 2.5 s of stepping so the lab's has probed), first
alone and then beside a process that keeps one core busy (a Python busy loop: the stand-in for a browser tab, a
viewer, a compile); the table gives each case's median time a frame (10 steps) and the ratio to the first policy. A
policy is OMP_WAIT_POLICY's value (PASSIVE, ACTIVE), "default" (libgomp's own: a thread spins 300,000 times before
it sleeps) or "spin:K" (GOMP_SPINCOUNT=K). Run the lab once beforehand, so no process pays for compiling.

What it found on this 2-core machine (three rounds, 2026-12-21): the passive policy makes the quiet machine's steps
on two threads 4.7 times slower at 400 particles, 2.8 at 1,024 and 1.27 at 10k (the sleeping thread's wake-up at
every parallel loop), so the lab keeps libgomp's default. With one core busy, one thread beat two at every size
under the default policy (0.86 against 2.09 ms at 400, 1.90 against 5.38 at 1,024, 10.8 against 30.5 at 10k,
137 against 281 at 100k), and with both cores busy (another run beside the busy loop) two threads took 306 ms a
frame at 400 particles against 2.9 on one. So the lab times both (sim.thread_choice); with the counts in turn
(three rounds), busy: 3.99, 1.73 and 1.80 ms at 1,024 (pool, one, lab), 34.2, 14.7 and 14.4 at 10k; quiet: 1.04,
1.57 and 1.04 at 1,024, 8.72, 10.96 and 8.74 at 10k.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

CHILD = r"""
import json, subprocess, sys, time
from sim import Params, Simulation
sizes, seconds = json.loads(sys.argv[1]), float(sys.argv[2])

def per_frame(sim, counts):
    # The counts in turn, in blocks, so the state's slow change (the block settling) and the machine's drift
    # reach each alike; the lab's own choice (None) steps 2.5 s first, so it has probed the other count
    settle = time.perf_counter()
    while time.perf_counter() - settle < 2.5:
        sim.step(10)
    spent, calls = dict.fromkeys(counts, 0.0), dict.fromkeys(counts, 0)
    for _ in range(BLOCKS):
        for threads in counts:
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < seconds / BLOCKS:
                sim.step(10, threads=threads)
                calls[threads] += 1
            spent[threads] += time.perf_counter() - t0
    return {threads: spent[threads] / calls[threads] for threads in counts}

BLOCKS = 8

out = {}
for n in sizes:
    sim = Simulation(Params(grid_size=max(1, round(n ** 0.5))))
    sim.step(200)  # past the lattice's first rebuilds
    for loaded in (False, True):
        hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if loaded else None
        try:
            if hog is not None:
                time.sleep(0.2)
            for threads, seconds_a_frame in per_frame(sim, (sim.step_threads, 1, None)).items():
                out[f"{n} {'busy' if loaded else 'quiet'} {threads or 'lab'}"] = seconds_a_frame
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()
print(json.dumps(out))
"""


def policy_env(policy: str) -> dict:
    """The environment of a process under `policy`: a spin count is a user's choice too (sim.wait_policy then
    leaves OMP_WAIT_POLICY unset), so "default" is libgomp's own, 300,000 spins."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    if policy == "default":
        env["GOMP_SPINCOUNT"] = "300000"
    elif policy.startswith("spin:"):
        env["GOMP_SPINCOUNT"] = policy.split(":", 1)[1]
    else:
        env["OMP_WAIT_POLICY"] = policy
    return env


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="400,1024,10000,100000")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=1.0, help="timed seconds per case and process")
    ap.add_argument("--policies", default="default,PASSIVE")
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    policies = args.policies.split(",")
    times = {p: {} for p in policies}
    for r in range(args.rounds):
        order = policies if r % 2 == 0 else policies[::-1]
        for policy in order:
            out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(sizes), str(args.seconds)],
                                 env=policy_env(policy), capture_output=True, text=True, check=True).stdout
            for case, seconds in json.loads(out.splitlines()[-1]).items():
                times[policy].setdefault(case, []).append(seconds)
        print(f"round {r + 1} of {args.rounds} done", flush=True)
    base = policies[0]
    print(f"\n{'case (particles, machine, threads)':<36}" + "".join(f"{p:>22}" for p in policies))
    for case in times[base]:
        cells = []
        for p in policies:
            med = statistics.median(times[p][case])
            ratio = med / statistics.median(times[base][case])
            cells.append(f"{1e3 * med:9.2f} ms ({ratio:5.2f}x)")
        print(f"{case:<36}" + "".join(f"{c:>22}" for c in cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
