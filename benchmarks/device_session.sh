#!/usr/bin/env bash
# One GPU visit, in calls of under 10 minutes each made back to back (the machine is kept
# between them only while warm), after `bash .device-warp/1/install.sh && source
# /tmp/mhvenv/bin/activate`. Every call packs what it measured into $OUT/results.tgz.
#   bash benchmarks/device_session.sh c1   # CUDA tests, throughput of the three precisions,
#                                          # then convergence runs until LIMIT seconds
#   bash benchmarks/device_session.sh c2   # convergence runs (continues from the cache)
#   bash benchmarks/device_session.sh camp # the paper's campaign at the fastest converged rate
#   bash benchmarks/device_session.sh job  # the default job (mhwarp run) and its time
# Environment: LIMIT (seconds of convergence runs in this call, default 420), JOBS
# (runs at once, default 4), RUNS (the plan, AXIS=VALUE ...), RATE (the campaign's rate
# when no rate of the cache has converged). `camp` needs `.device-wheels` (dask) in carry.
set -uo pipefail
out=${OUT:-/tmp/out}; mkdir -p "$out"
res=/tmp/res; mkdir -p $res
conv=/tmp/conv
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee $res/card.txt
export MHWARP_COMMIT=${MHWARP_COMMIT:-$(cat .commit 2>/dev/null || echo unknown)}
pack() {
  mkdir -p $res/conv-runs; cp $conv/runs/*.json $res/conv-runs/ 2>/dev/null
  tar czf "$out/results.tgz" -C $res .
}
# the order in which the runs add most: base and the rate ladder first
RUNS=${RUNS:-"rate=0.05 rate=0.025 rate=0.2 rate=0.4 dt=0.4 precision=float32 precision=float64 damping=0.3 size=24000 dt=0.2 damping=0.5"}
convergence() {  # $1: seconds
  timeout "$1" python benchmarks/convergence.py --device cuda:0 --out $conv --results $res --jobs "${JOBS:-4}" \
    --runs $RUNS > $res/convergence-$2.log 2>&1
  echo "convergence rc=$?"; grep -c "MPa at" $res/convergence-$2.log; tail -n 3 $res/convergence-$2.log
  python benchmarks/convergence.py --report --out $conv --results $res > /dev/null 2>&1
}
case ${1:-c1} in
c1)
  timeout 200 python -m pytest -q -rs tests --device cuda:0 -p no:cacheprovider -p no:logging > $res/pytest-cuda.txt 2>&1
  echo "pytest rc=$?"; tail -n 8 $res/pytest-cuda.txt
  timeout 90 python benchmarks/throughput.py --device cuda:0 --sizes 6000 4000000 --bonded \
    --precision float32 mixed float64 --no-baseline --out $res --name throughput-cuda-bonded-precision 2>&1 | tail -n 7
  pack
  convergence "${LIMIT:-240}" c1; pack
  ;;
c2|c3|c4)
  convergence "${LIMIT:-540}" "$1"; pack
  ;;
camp)
  # the paper's campaign at the fastest converged rate of the convergence runs on this machine
  python -c "import distributed" 2>/dev/null || pip install -q --no-index --find-links .device-wheels "dask[distributed]" 2>&1 | tail -2
  read -r rate pressures <<< "$(python benchmarks/convergence.py --out $conv --choose-rate 2>/dev/null)"
  echo "converged rate: ${rate:-?} (pressures ${pressures:-none})"
  if [ -z "${rate:-}" ] || [ "$rate" = none ]; then rate=${RATE:-0.05}; echo "none converged: RATE=$rate"; fi
  printf '[shear]\nstrain_rate = %s\n' "$rate" > /tmp/camp.toml
  timeout "${LIMIT:-540}" mhwarp campaign /tmp/camp.toml --device cuda:0 --workers "${JOBS:-4}" --output /tmp/camp \
    > $res/campaign.log 2>&1; echo "campaign rc=$?"; tail -n 14 $res/campaign.log
  mkdir -p $res/campaign; cp /tmp/camp/campaign.* /tmp/camp/*.png $res/campaign/ 2>/dev/null
  for d in /tmp/camp/S*; do cp $d/summary.json $res/campaign/$(basename $d)-summary.json 2>/dev/null; done; pack
  ;;
job)
  mhwarp run --device cuda:0 --output /tmp/job > $res/job.log 2>&1
  tail -n 25 $res/job.log; cp /tmp/job/summary.json $res/job-summary.json 2>/dev/null; pack
  ;;
esac
