#!/usr/bin/env bash
# The ensemble convergence study in the order its answers are needed, on the CPU, two runs
# at a time; every finished run is cached in benchmarks/results/convergence-runs, so calling
# this again goes on where it stopped. PYTHON, JOBS and OUT may be set (defaults below).
set -uo pipefail
here=$(cd "$(dirname "$0")" && pwd)
py=${PYTHON:-python}; jobs=${JOBS:-2}; out=${OUT:-/tmp/mhwarp-convergence}
cache=${CACHE:-$here/results/convergence-runs}
conv() { "$py" "$here/convergence.py" --jobs "$jobs" --out "$out" --cache "$cache" --no-report --quiet "$@"; }
# 1 MPa: the rate ladder, damping while shearing, the time step, precision (3 seeds), cheapest first
conv --seeds 3 --pressures 1e6 --runs rate=0.05 rate=0.1 damping=0.35 rate=0.025 precision=float64 dt=0.4
# 2 MPa: the rate ladder (3 seeds)
conv --seeds 3 --pressures 2e6 --runs rate=0.05 rate=0.1 rate=0.025
# the specimen size: 6,000 disks against 1,500 (2 seeds)
conv --seeds 2 --pressures 1e6 --runs size=6000
# more seeds where three leave the verdict open
conv --seeds 5 --pressures 1e6 --runs rate=0.05 rate=0.025 damping=0.35
