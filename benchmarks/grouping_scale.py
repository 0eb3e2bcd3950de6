#!/usr/bin/env python3
"""Friend-of-friend grouping at survey scale: time and peak memory.

Each case runs in a fresh child process of the repository's ``.venv`` interpreter (or the
one running this script, with ``--python``), so the peaks do not mix::

    .venv/bin/python benchmarks/grouping_scale.py [--density 30] [--json out.json]

Cases: 10^4, 10^5 and 10^6 objects at uniform random positions at a survey density
(default 30 per arcmin^2, about Euclid's, so 10^6 objects cover about 9 deg^2, on a square
patch straddling RA = 0), 10^4 objects at one position (the case that once took 2.87 GB
because every pair was listed) and 10^5 objects uniform in a disc of radius 10 arcsec (one
group, ~300 objects per arcsec^2). r_friend = 1 arcsec.

Peak memory is the rise of the child's resident set above its level just before the call
(Linux: the peak is reset through /proc/self/clear_refs and read from VmHWM), so it counts
every allocation, C++ ones of the k-d tree included, and not the input arrays. The time is
the best of ``--repeat`` calls (default 3; 1 for the largest case).
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, sys, time
import numpy as np
from lensmc.pipeline import friends_of_friends

n, density, layout, repeat = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3], int(sys.argv[4])
rng = np.random.default_rng(12345)
if layout == "coincident":
    ra, dec = np.full(n, 150.0), np.full(n, 2.0)
elif layout == "clump":  # uniform in a disc of radius 10 arcsec
    radius = 10.0 / 3600.0 * np.sqrt(rng.uniform(0, 1, n))
    angle = rng.uniform(0, 2 * np.pi, n)
    ra, dec = 150.0 + radius * np.cos(angle), 2.0 + radius * np.sin(angle)
else:
    side = np.sqrt(n / density) / 60.0  # degrees; a square patch centred on RA = 0, Dec = 0
    ra = (rng.uniform(-0.5, 0.5, n) * side) % 360.0
    dec = np.degrees(np.arcsin(rng.uniform(-1, 1, n) * np.sin(np.radians(0.5 * side))))


def status(key):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    return None


best, peak = np.inf, 0
for _ in range(repeat):
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # reset VmHWM to the current resident set
        before = status("VmRSS")
    except OSError:
        before = None
    start = time.perf_counter()
    labels = friends_of_friends(ra, dec, 1.0)
    best = min(best, time.perf_counter() - start)
    if before is not None:
        peak = max(peak, status("VmHWM") - before)
    del labels
labels = friends_of_friends(ra, dec, 1.0)
sizes = np.bincount(labels)
print(json.dumps({"n": n, "layout": layout, "seconds": best,
                  "peak_mb": peak / 1e6 if before is not None else None,
                  "groups": int(len(sizes)), "largest_group": int(sizes.max()),
                  "in_groups_of_2_or_more": int(sizes[sizes > 1].sum())}))
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--python", default=str(ROOT / ".venv" / "bin" / "python"),
                        help="interpreter with lensmc installed (default: the .venv's)")
    parser.add_argument("--density", type=float, default=30.0,
                        help="objects per arcmin^2 for the random cases (default 30)")
    parser.add_argument("--repeat", type=int, default=3, help="calls per case (best time)")
    parser.add_argument("--json", help="also write the raw results here")
    args = parser.parse_args()
    cases = [(10**4, "random"), (10**5, "random"), (10**6, "random"), (10**4, "coincident"),
             (10**5, "clump")]
    results = []
    for n, layout in cases:
        repeat = 1 if n >= 10**6 else args.repeat
        output = subprocess.run(
            [args.python, "-c", CHILD, str(n), str(args.density), layout, str(repeat)],
            check=True, capture_output=True, text=True).stdout
        results.append(json.loads(output.strip().splitlines()[-1]))
        print(f"done: {results[-1]}", file=sys.stderr, flush=True)
    print(f"friend-of-friend, r_friend = 1\", random cases at {args.density:g} / arcmin^2\n")
    print("| objects | layout | time (s) | peak memory (MB) | groups | largest |")
    print("|---:|---|---:|---:|---:|---:|")
    for r in results:
        peak = "n/a" if r["peak_mb"] is None else f"{r['peak_mb']:.1f}"
        layout = {"random": "random", "coincident": "one position",
                  "clump": "10\" disc"}[r["layout"]]
        print(f"| {r['n']:,} | {layout} | {r['seconds']:.3f} | {peak} | {r['groups']:,} | "
              f"{r['largest_group']:,} |")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
