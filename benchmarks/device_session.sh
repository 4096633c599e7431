#!/usr/bin/env bash
# GPU visit, after .device-warp/1/install.sh and `source /tmp/mhvenv/bin/activate`.
#   bash benchmarks/device_session.sh tests   # CUDA test suite, then throughput benchmarks
#   bash benchmarks/device_session.sh jobs    # the default job and the paper's campaign on the GPU
#   bash benchmarks/device_session.sh more    # tests, bonded throughput, a 1M-disk specimen
#   bash benchmarks/device_session.sh rest    # bonded float32/64, specialisation, 100M disks, 1M specimen
#   second visit, in three calls (each under 10 minutes):
#   bash benchmarks/device_session.sh t       # CUDA tests
#   bash benchmarks/device_session.sh b       # bonded float32/64, specialisation, step profiles
#   bash benchmarks/device_session.sh s       # 1M-disk specimen, 100M disks, the default job
#   bash benchmarks/device_session.sh final   # one call: 1M specimen, throughput, profile, default job, tests
#                                             # (everything in $OUT/results.tgz: few files come back)
#   bash benchmarks/device_session.sh v       # one call: bonded float64/32 beside the baseline, CUDA tests
#   bash benchmarks/device_session.sh m1      # the 1M-disk specimen, CUDA engine tests; m1r: its consolidation again
#                                             # from the generation checkpoint; m2: all CUDA tests, default job
set -uo pipefail
out=${OUT:-/tmp/out}; mkdir -p "$out"
python -c "import distributed" 2>/dev/null || pip install -q --no-index --find-links .device-wheels "dask[distributed]" 2>&1 | tail -2
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/card.txt"
# the packed modes (final, last, v, m1, m2) gather their files in one tarball: few files come back
res=/tmp/res; mkdir -p $res; cp "$out/card.txt" $res/
pack() { tar czf "$out/results.tgz" -C $res .; }
cuda_tests() {  # the CUDA test suite within $1 seconds
  timeout "$1" python -m pytest -q tests --device cuda:0 -p no:cacheprovider -p no:logging > $res/pytest-cuda.txt 2>&1
  echo "pytest rc=$?"; tail -n 6 $res/pytest-cuda.txt; pack
}
case ${1:-tests} in
tests)
  python -m pytest -q tests --device cuda:0 -p no:cacheprovider -p no:logging > "$out/pytest-cuda.txt" 2>&1
  echo "pytest rc=$?"; tail -n 4 "$out/pytest-cuda.txt"
  python benchmarks/throughput.py --device cuda:0 --sizes 6000 1000000 4000000 16000000 64000000 \
    --precision float32 --out "$out" --name throughput-cuda-float32 2>&1 | tail -n 6
  python benchmarks/throughput.py --device cuda:0 --sizes 6000 4000000 16000000 \
    --precision float64 --out "$out" --name throughput-cuda-float64 2>&1 | tail -n 4
  ;;
more)
  python -m pytest -q tests --device cuda:0 -p no:cacheprovider -p no:logging > "$out/pytest-cuda.txt" 2>&1
  echo "pytest rc=$?"; tail -n 3 "$out/pytest-cuda.txt"
  python benchmarks/throughput.py --device cuda:0 --sizes 6000 4000000 --bonded \
    --precision float32 --out "$out" --name throughput-cuda-bonded-float32 --no-baseline 2>&1 | tail -n 3
  timeout 90 python benchmarks/specimen_scale.py --device cuda:0 --particles 1000000 --out "$out" 2>&1 | tail -n 9
  ;;
rest)
  # what the budget of 2026-12-14 did not reach (issues #4 and #6)
  python benchmarks/throughput.py --device cuda:0 --sizes 6000 1000000 4000000 16000000 --bonded \
    --precision float32 --out "$out" --name throughput-cuda-bonded-float32 2>&1 | tail -n 5
  python benchmarks/throughput.py --device cuda:0 --sizes 6000 1000000 --bonded \
    --precision float64 --out "$out" --name throughput-cuda-bonded-float64 --no-baseline 2>&1 | tail -n 3
  python benchmarks/throughput.py --device cuda:0 --sizes 6000 4000000 --generic --no-baseline \
    --out "$out" --name specialization-cuda 2>&1 | tail -n 3
  python benchmarks/throughput.py --device cuda:0 --sizes 100000000 --no-baseline --steps 50 \
    --out "$out" --name throughput-cuda-100M 2>&1 | tail -n 2
  python benchmarks/specimen_scale.py --device cuda:0 --particles 1000000 --out "$out" 2>&1 | tail -n 9
  ;;
t)
  timeout 420 python -m pytest -q tests --device cuda:0 -p no:cacheprovider -p no:logging > "$out/pytest-cuda.txt" 2>&1
  echo "pytest rc=$?"; tail -n 12 "$out/pytest-cuda.txt"
  ;;
b)
  timeout 200 python benchmarks/throughput.py --device cuda:0 --sizes 6000 1000000 4000000 16000000 --bonded \
    --precision float32 --out "$out" --name throughput-cuda-bonded-float32 2>&1 | tail -n 5
  timeout 90 python benchmarks/throughput.py --device cuda:0 --sizes 6000 1000000 4000000 --bonded \
    --precision float64 --out "$out" --name throughput-cuda-bonded-float64 --no-baseline 2>&1 | tail -n 4
  timeout 90 python benchmarks/throughput.py --device cuda:0 --sizes 6000 4000000 --generic --no-baseline \
    --out "$out" --name specialization-cuda 2>&1 | tail -n 3
  timeout 60 python benchmarks/step_profile.py --device cuda:0 --particles 6000 --bonded --out "$out" 2>&1 | tail -n 14
  timeout 60 python benchmarks/step_profile.py --device cuda:0 --particles 6000 --out "$out" 2>&1 | tail -n 3
  ;;
s)
  timeout 330 python benchmarks/specimen_scale.py --device cuda:0 --particles 1000000 --out "$out" > "$out/specimen-1M.log" 2>&1
  echo "specimen rc=$?"; grep -v Module "$out/specimen-1M.log" | tail -n 16
  timeout 150 python benchmarks/throughput.py --device cuda:0 --sizes 100000000 --no-baseline --steps 50 \
    --out "$out" --name throughput-cuda-100M 2>&1 | tail -n 2
  SECONDS=0
  timeout 100 mhwarp run --device cuda:0 --output /tmp/default > /tmp/default.log 2>&1; echo "default rc=$?"
  echo "default job seconds: $SECONDS" | tee "$out/default-time.txt"
  grep -v Module /tmp/default.log | tail -n 4
  ;;
final|last)
  # final: 1M specimen, throughput, profile, default job, CUDA tests; last: the first three, shorter
  if [ "$1" = final ]; then limits=(300 100 60); else limits=(200 60 30); fi
  timeout ${limits[0]} python benchmarks/specimen_scale.py --device cuda:0 --particles 1000000 --out $res \
    > $res/specimen-1M.log 2>&1
  echo "specimen rc=$?"; grep -v Module $res/specimen-1M.log | tail -n 12; pack
  timeout ${limits[1]} python benchmarks/throughput.py --device cuda:0 --sizes 6000 4000000 16000000 --bonded \
    --no-baseline --precision float32 --out $res --name throughput-cuda-bonded-float32-fused 2>&1 | tail -n 4; pack
  timeout ${limits[2]} python benchmarks/step_profile.py --device cuda:0 --particles 6000 --bonded --out $res 2>&1 \
    | tail -n 9; pack
  [ "$1" = last ] && exit 0
  timeout 60 python benchmarks/throughput.py --device cuda:0 --sizes 6000 4000000 --no-baseline \
    --precision float32 --out $res --name throughput-cuda-float32-fused 2>&1 | tail -n 3
  SECONDS=0
  timeout 60 mhwarp run --device cuda:0 --output /tmp/default > $res/default.log 2>&1; echo "default rc=$?"
  echo "default job seconds: $SECONDS" | tee $res/default-time.txt; grep -v Module $res/default.log | tail -n 2; pack
  cuda_tests 150
  ;;
v)
  # one call: CUDA tests, bonded float64 and float32 (fused kernel) each beside the naive baseline
  timeout 150 python benchmarks/throughput.py --device cuda:0 --sizes 6000 1000000 4000000 --bonded \
    --precision float64 --out $res --name throughput-cuda-bonded-float64 2>&1 | tail -n 4; pack
  timeout 170 python benchmarks/throughput.py --device cuda:0 --sizes 6000 4000000 16000000 --bonded \
    --precision float32 --out $res --name throughput-cuda-bonded-float32-fused 2>&1 | tail -n 4; pack
  cuda_tests 240
  ;;
m1|m1r|m2)
  # m1: the 1M-disk specimen (generation and consolidation), CUDA engine tests; m1r: the same
  # specimen's consolidation again from its generation checkpoint (a warm machine, after m1
  # ran out of time); m2: CUDA tests and the default job
  if [ "$1" != m2 ]; then
    resume=""; [ "$1" = m1r ] && resume=--resume
    timeout ${SPECIMEN_LIMIT:-450} python benchmarks/specimen_scale.py --device cuda:0 --particles 1000000 --out $res \
      --consolidation-max-steps ${MAX_STEPS:-600000} $resume > $res/specimen-1M$resume.log 2>&1
    echo "specimen rc=$?"; grep -v Module $res/specimen-1M$resume.log | tail -n 14; pack
    timeout ${TESTS_LIMIT:-60} python -m pytest -q tests/test_engine.py --device cuda:0 -p no:cacheprovider \
      -p no:logging -k "fused or agree or deterministic" > $res/pytest-cuda-engine.txt 2>&1
    echo "pytest engine rc=$?"; tail -n 3 $res/pytest-cuda-engine.txt; pack; exit 0
  fi
  cuda_tests 240
  SECONDS=0
  timeout 90 mhwarp run --device cuda:0 --output /tmp/default > $res/default.log 2>&1; echo "default rc=$?"
  echo "default job seconds: $SECONDS" | tee $res/default-time.txt; grep -v Module $res/default.log | tail -n 3; pack
  ;;
jobs)
  SECONDS=0
  mhwarp run --device cuda:0 --output /tmp/default > /tmp/default.log 2>&1; echo "default rc=$?"
  echo "default job seconds: $SECONDS" | tee "$out/default-time.txt"
  tail -n 3 /tmp/default.log
  SECONDS=0
  mhwarp campaign --device cuda:0 --workers ${WORKERS:-4} --output /tmp/campaign > /tmp/campaign.log 2>&1; echo "campaign rc=$?"
  echo "campaign seconds: $SECONDS" | tee -a "$out/default-time.txt"
  tail -n 25 /tmp/campaign.log
  tar czf "$out/jobs.tar.gz" -C /tmp default/summary.json default/results.h5 default.log campaign.log \
    campaign/campaign.md campaign/campaign.h5 $(cd /tmp && ls campaign/*/results.h5 campaign/*/summary.json 2>/dev/null)
  ;;
esac
