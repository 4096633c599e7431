#!/usr/bin/env bash
# One GPU visit, in calls of under 10 minutes each made back to back (the machine is kept
# between them only while warm), after `bash .device-warp/1/install.sh && source
# /tmp/mhvenv/bin/activate`. Every call packs what it measured into $OUT/results.tgz;
# caches live in /tmp of the machine, so a later call of the same visit goes on from them.
#   bash benchmarks/device_session.sh v1    # CUDA tests (-rs), throughput, rolling calibration
#   bash benchmarks/device_session.sh v2    # the campaigns without and with the calibrated
#                                           # mu_r at the defaults, side by side
#   bash benchmarks/device_session.sh large # generation and consolidation at 24,000 to 1,000,000 disks
#   bash benchmarks/device_session.sh job   # the default job (mhwarp run) and its time
#   bash benchmarks/device_session.sh visit # issue 17, call 1: CUDA suite, step profiles, bonded
#                                           # throughput (about 8 minutes)
#   bash benchmarks/device_session.sh visit2 # call 2, right after: unbonded throughput, copy
#                                           # bandwidth and bytes per particle-step, a batch of 1, 4
#                                           # and 12 specimens against one alone, the default job
#   bash benchmarks/device_session.sh batch # call 3: one run and the 12-run matrix batched
#                                           # (--batched), both to FINAL strain, timed (needs
#                                           # .device-wheels in carry)
#   bash benchmarks/device_session.sh diag  # a short look: suite, step profile, 6k and 4M throughput
#   bash benchmarks/device_session.sh size  # the convergence study's size axis (6,000 against
#                                           # 24,000 disks at the defaults; cached, resumable)
#   bash benchmarks/device_session.sh v3a   # this visit, call 1: CUDA suite, throughput (bonded,
#                                           # unbonded; mixed, float32; 6,000 to 4M), bandwidth
#   bash benchmarks/device_session.sh v3b   # call 2: the main job timed, then the 12-run matrix to
#                                           # 15 % batched (needs .device-wheels in carry)
#   bash benchmarks/device_session.sh v3c   # call 3: seeds 2-4 of every S_Hb at 1 MPa, batched
#   bash benchmarks/device_session.sh v4b   # issue 28 first: the 12-run matrix at 6,000 disks to 15 %
#                                           # batched, then (LIMIT2) seeds 2-3 of every S_Hb at 1 MPa
#   bash benchmarks/device_session.sh v4c   # the choice study (benchmarks/choices.py) at 1,500 disks,
#                                           # one batch an alternative (ALTS, LIMIT seconds each)
#   bash benchmarks/device_session.sh v4d   # issue 28 at once, one process each on the GPU side by side:
#                                           # seeds 2-4 of every S_Hb at 1 MPa (6,000 disks), the
#                                           # campaign with mu_r = 0.151 (6,000), the choice study's
#                                           # defaults, takeover and ell-common-radius (1,500), and the
#                                           # CUDA suite of the tree in main/ (if sent); LIMIT each
#   bash benchmarks/device_session.sh million # the whole biaxial test at 1,000,000 disks: runs
#                                           # within LIMIT, then each later call made while the
#                                           # machine is still warm resumes it from its newest
#                                           # checkpoint (issue 16)
# Environment: LIMIT (seconds of runs in this call), JOBS (runs at once, default 6), MU_R (the
# campaign's mu_r when the calibration chose none). v2 needs `.device-wheels` (dask) in carry.
set -uo pipefail
out=${OUT:-/tmp/out}; mkdir -p "$out"
res=/tmp/res; mkdir -p $res
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee $res/card.txt
export MHWARP_COMMIT=${MHWARP_COMMIT:-$(cat .commit 2>/dev/null || echo unknown)}
pack() { tar czf "$out/results.tgz" -C $res .; }
dask() { python -c "import distributed" 2>/dev/null || pip install -q --no-index --find-links .device-wheels \
  "dask[distributed]" 2>&1 | tail -2; }
calibrate() {  # $1: seconds
  timeout "$1" python benchmarks/rolling_calibration.py --device cuda:0 --out /tmp/roll --results $res \
    --jobs "${JOBS:-6}" > $res/rolling-calibration.log 2>&1
  echo "calibration rc=$?"; tail -n 12 $res/rolling-calibration.log
  python benchmarks/rolling_calibration.py --report --device cuda:0 --out /tmp/roll --results $res > /dev/null 2>&1
}
campaign() {  # $1: folder, $2: seconds, $3: mu_r (0: none)
  printf '[contact]\nrolling_coefficient = %s\n' "$3" > /tmp/camp-$3.toml
  timeout "$2" mhwarp campaign /tmp/camp-$3.toml --device cuda:0 --workers "${JOBS:-6}" --output "$1" \
    --overwrite > $res/$(basename "$1").log 2>&1
  echo "campaign mu_r=$3 rc=$?"; tail -n 14 $res/$(basename "$1").log
  mkdir -p $res/$(basename "$1"); cp "$1"/campaign.* "$1"/*.png $res/$(basename "$1")/ 2>/dev/null
  for d in "$1"/S*; do cp $d/summary.json $res/$(basename "$1")/$(basename $d)-summary.json 2>/dev/null; done
}
gpu_campaign() {  # $1: folder, $2: seconds, then campaign options; runs without VTK, packed with results.h5
  local folder=$1 limit=$2 scene=${SCENE:-/tmp/novtk.toml}; shift 2
  [ -n "${SCENE:-}" ] || printf '[run]\noutput_vtk = false\n' > /tmp/novtk.toml
  start=$(date +%s.%N)
  timeout "$limit" mhwarp campaign "$scene" --batched --device cuda:0 --workers "${JOBS:-6}" \
    --output "$folder" --overwrite "$@" > $res/$(basename "$folder").log 2>&1
  echo "campaign $(basename "$folder") rc=$? $(python -c "print(round($(date +%s.%N) - $start, 1))") s"
  tail -n 30 $res/$(basename "$folder").log
  mkdir -p $res/$(basename "$folder")
  cp "$folder"/campaign.* "$folder"/*.png $res/$(basename "$folder")/ 2>/dev/null
  local h5=/tmp/h5/$(basename "$folder"); mkdir -p $h5
  for d in "$folder"/S*; do
    cp $d/summary.json $res/$(basename "$folder")/$(basename $d)-summary.json 2>/dev/null
    cp $d/results.h5 $h5/$(basename $d)-results.h5 2>/dev/null
  done
  # the runs' results files in a file of their own (what comes back is at most 16 MiB a file)
  tar czf "$out/$(basename "$folder")-h5.tgz" -C $h5 . && ls -la "$out/$(basename "$folder")-h5.tgz"
}
case ${1:-v1} in
v3a)
  # issue 32, call 1 of this visit: the CUDA suite, then throughput in mixed and float32 at
  # 6,000, 1M and 4M disks, bonded and unbonded, and bytes per particle-step
  suite=$res/pytest-cuda-$MHWARP_COMMIT.txt
  timeout 260 python -m pytest -q -rs tests --device cuda:0 -p no:cacheprovider > $suite 2>&1
  echo "pytest rc=$?"; tail -n 14 $suite; pack
  timeout 140 python benchmarks/throughput.py --device cuda:0 --sizes 6000 1000000 4000000 --bonded \
    --precision mixed float32 --no-baseline --out $res --name throughput-cuda-bonded 2>&1 | tail -n 8; pack
  timeout 110 python benchmarks/throughput.py --device cuda:0 --sizes 6000 1000000 4000000 \
    --precision mixed float32 --out $res --name throughput-cuda 2>&1 | tail -n 10; pack
  timeout 40 python benchmarks/bandwidth.py --device cuda:0 --out $res \
    --throughput $res/throughput-cuda.json $res/throughput-cuda-bonded.json 2>&1 | tail -n 14; pack
  ;;
v3b)
  # call 2: the main job on the GPU, timed; then the paper's 12-run matrix at 6,000 disks to
  # 15 % as one batch (--batched), timed against it (issues 32 and 28)
  dask
  start=$(date +%s.%N)
  timeout "${LIMIT:-200}" mhwarp run --device cuda:0 --output /tmp/job --overwrite > $res/job.log 2>&1
  echo "job rc=$? $(python -c "print(round($(date +%s.%N) - $start, 1))") s"; tail -n 8 $res/job.log
  cp /tmp/job/summary.json $res/job-summary.json 2>/dev/null; cp /tmp/job/results.h5 $res/job-results.h5 2>/dev/null
  pack
  gpu_campaign /tmp/matrix "${LIMIT2:-360}"; pack
  ;;
v3c)
  # call 3, on what is left: more specimens at 1 MPa (seeds 2 to 4 of every S_Hb), batched
  dask
  seed=$(python -c "from mhwarp.biaxial import load_scene; print(load_scene(None).seed + 1)")
  printf '[run]\noutput_vtk = false\nseed = %s\n' "$seed" > /tmp/seeds.toml
  SCENE=/tmp/seeds.toml gpu_campaign /tmp/seeds "${LIMIT:-300}" --pressures 1e6 --seeds "${SEEDS:-3}"; pack
  ;;
v4b)
  dask
  gpu_campaign /tmp/matrix "${LIMIT:-400}"; pack
  seed=$(python -c "from mhwarp.biaxial import load_scene; print(load_scene(None).seed + 1)")
  printf '[run]\noutput_vtk = false\nseed = %s\n' "$seed" > /tmp/seeds.toml
  SCENE=/tmp/seeds.toml gpu_campaign /tmp/seeds "${LIMIT2:-150}" --pressures 1e6 --seeds 2; pack
  ;;
v4c)
  dask
  for alt in ${ALTS:-defaults takeover ell-common-radius damping-0.35 rolling-0.151}; do
    start=$(date +%s.%N)
    timeout "${LIMIT:-120}" python benchmarks/choices.py --run $alt --device cuda:0 --batched --particles 1500 \
      --seeds "${SEEDS:-2}" --results /tmp/chres > $res/choices-$alt.log 2>&1
    echo "choices $alt rc=$? $(python -c "print(round($(date +%s.%N) - $start, 1))") s"; tail -n 4 $res/choices-$alt.log
    # the campaign tables and the runs' summaries come back (not the runs' results files)
    mkdir -p $res/choices-1500/$alt; cp /tmp/chres/choices-1500/$alt/campaign.* $res/choices-1500/$alt/ 2>/dev/null
    for d in /tmp/chres/choices-1500/$alt/S*; do cp $d/summary.json $res/choices-1500/$alt/$(basename $d)-summary.json \
      2>/dev/null; done
    pack
  done
  python benchmarks/choices.py --report --particles 1500 --results $res 2>&1 | tail -n 5; pack
  ;;
v4d)
  dask
  seed=$(python -c "from mhwarp.biaxial import load_scene; print(load_scene(None).seed + 1)")
  printf '[run]\noutput_vtk = false\nseed = %s\n' "$seed" > /tmp/seeds.toml
  printf '[run]\noutput_vtk = false\n[contact]\nrolling_coefficient = 0.151\n' > /tmp/roll151.toml
  lim=${LIMIT:-500}
  SCENE=/tmp/seeds.toml gpu_campaign /tmp/seeds "$lim" --pressures 1e6 --seeds 3 > $res/v4d-seeds.txt 2>&1 &
  SCENE=/tmp/roll151.toml gpu_campaign /tmp/roll151 "$lim" > $res/v4d-roll151.txt 2>&1 &
  for alt in ${ALTS:-defaults takeover ell-common-radius}; do
    ( start=$(date +%s.%N)
      timeout "$lim" python benchmarks/choices.py --run $alt --device cuda:0 --batched --particles 1500 \
        --seeds "${SEEDS:-3}" --out /tmp/mhwarp-choices-$alt --results /tmp/chres > $res/choices-$alt.log 2>&1
      echo "choices $alt rc=$? $(python -c "print(round($(date +%s.%N) - $start, 1))") s"; tail -n 4 $res/choices-$alt.log
      mkdir -p /tmp/chh5/$alt; cp -r /tmp/chres/choices-1500/$alt/. /tmp/chh5/$alt/ 2>/dev/null
      tar czf "$out/choices-$alt-h5.tgz" -C /tmp/chh5/$alt . ) > $res/v4d-choices-$alt.txt 2>&1 &
  done
  if [[ -d main ]]; then
    ( python3 -m venv /tmp/mainvenv && cp /tmp/mhvenv/lib/python3*/site-packages/mh-base.pth \
        /tmp/mainvenv/lib/python3*/site-packages/ && cd main && /tmp/mainvenv/bin/python -m pip install -q --no-deps \
        --no-build-isolation --no-index -e . && timeout 300 /tmp/mainvenv/bin/python -m pytest -q -rs tests \
        --device cuda:0 -p no:cacheprovider ) > $res/pytest-cuda-main-$(cat main/.commit 2>/dev/null).txt 2>&1 &
  fi
  wait; cat $res/v4d-*.txt; tail -n 5 $res/pytest-cuda-main-*.txt; pack
  ;;
v1)
  suite=$res/pytest-cuda-$MHWARP_COMMIT.txt  # the name benchmarks/targets.py reads
  timeout 240 python -m pytest -q -rs tests --device cuda:0 -p no:cacheprovider > $suite 2>&1
  echo "pytest rc=$?"; tail -n 12 $suite; pack
  timeout 100 python benchmarks/throughput.py --device cuda:0 --sizes 6000 4000000 --bonded \
    --precision float32 mixed float64 --no-baseline --out $res --name throughput-cuda-bonded-precision 2>&1 | tail -n 7
  timeout 60 python benchmarks/throughput.py --device cuda:0 --sizes 6000 4000000 --precision float32 mixed \
    --no-baseline --out $res --name throughput-cuda-unbonded-precision 2>&1 | tail -n 5
  pack
  calibrate "${LIMIT:-150}"; pack
  ;;
v2)
  # both campaigns at once (the GPU is launch-bound at 6,000 disks: runs overlap well), then
  # the comparison; mu_r from the calibration of v1, else MU_R
  dask
  python benchmarks/rolling_calibration.py --report --device cuda:0 --out /tmp/roll --results $res > /dev/null 2>&1
  mu=$(python -c "import json; print(json.load(open('$res/rolling-calibration-cuda.json'))['chosen'] or '')" 2>/dev/null)
  mu=${mu:-${MU_R:-0.1}}; mu=$(python -c "print(round($mu, 3))"); echo "mu_r = $mu"
  campaign /tmp/camp-none "${LIMIT:-540}" 0 & campaign /tmp/camp-roll "${LIMIT:-540}" "$mu" & wait; pack
  python benchmarks/rolling_campaign.py --without /tmp/camp-none --with /tmp/camp-roll --mu-r "$mu" \
    --name campaign-rolling-cuda --results $res 2>&1 | tail -n 25; pack
  ;;
batch)
  # issue 17: the matrix as one batch against one run, same final strain, same call
  dask
  final=${FINAL:-0.01}
  start=$(date +%s.%N)
  timeout "${LIMIT:-200}" mhwarp run --device cuda:0 --final-strain $final --output /tmp/one --overwrite \
    > $res/one-run.log 2>&1; echo "one run rc=$? $(python -c "print(round($(date +%s.%N) - $start, 1))") s"
  cp /tmp/one/summary.json $res/one-run-summary.json 2>/dev/null
  start=$(date +%s.%N)
  timeout "${LIMIT2:-330}" mhwarp campaign --batched --device cuda:0 --final-strain $final --workers "${JOBS:-6}" \
    --output /tmp/matrix --overwrite > $res/batched-campaign.log 2>&1
  echo "batched matrix rc=$? $(python -c "print(round($(date +%s.%N) - $start, 1))") s"; tail -n 22 $res/batched-campaign.log
  mkdir -p $res/batched-campaign; cp /tmp/matrix/campaign.* $res/batched-campaign/ 2>/dev/null
  for d in /tmp/matrix/S*; do cp $d/summary.json $res/batched-campaign/$(basename $d)-summary.json 2>/dev/null; done
  pack
  ;;
large)
  # issue 16: generation and consolidation against N (continue with --resume in a later call)
  timeout "${LIMIT:-540}" python benchmarks/specimen_scale.py --device cuda:0 --particles 24000 100000 1000000 \
    --out $res ${RESUME:+--resume} > $res/specimen-scale.log 2>&1; echo "scale rc=$?"; tail -n 12 $res/specimen-scale.log
  pack
  ;;
size)
  timeout "${LIMIT:-540}" python benchmarks/convergence.py --device cuda:0 --axes size --jobs 2 --out /tmp/conv \
    --results $res > $res/convergence-size.log 2>&1; echo "size rc=$?"; tail -n 12 $res/convergence-size.log
  pack
  ;;
million)
  # GPU memory every 5 s beside the run; the stages' seconds are in the summary and the log
  nvidia-smi --query-gpu=timestamp,memory.used --format=csv,noheader -l 5 >> $res/million-memory.csv &
  smi=$!
  printf '[specimen]\nparticle_count = 1000000\n' > /tmp/million.toml
  latest=$(ls -t /tmp/million/checkpoints/*.h5 2>/dev/null | head -n 1)
  if [ -n "$latest" ]; then
    echo "resuming from $latest"
    timeout "${LIMIT:-540}" mhwarp resume "$latest" --device cuda:0 >> $res/million.log 2>&1
  else
    timeout "${LIMIT:-540}" mhwarp run /tmp/million.toml --device cuda:0 --output /tmp/million >> $res/million.log 2>&1
  fi
  echo "million rc=$?"; kill $smi; tail -n 20 $res/million.log
  cp /tmp/million/summary.json /tmp/million/*.png $res/ 2>/dev/null
  ls -la /tmp/million /tmp/million/checkpoints /tmp/million/vtk 2>/dev/null | head -n 40 > $res/million-files.txt
  du -sh /tmp/million/vtk/* 2>/dev/null >> $res/million-files.txt
  pack
  ;;
diag)
  # a short look before engine work: the suite, where a small bonded step goes, default precision at 6k and 4M
  suite=$res/pytest-cuda-$MHWARP_COMMIT.txt
  timeout 240 python -m pytest -q -rs tests --device cuda:0 -p no:cacheprovider > $suite 2>&1
  echo "pytest rc=$?"; tail -n 12 $suite; pack
  timeout 60 python benchmarks/step_profile.py --device cuda:0 --particles 6000 --bonded --out $res 2>&1 | tail -n 12
  timeout 90 python benchmarks/throughput.py --device cuda:0 --sizes 6000 4000000 --bonded --precision mixed \
    --no-baseline --out $res --name throughput-cuda-bonded-diag 2>&1 | tail -n 5
  timeout 60 python benchmarks/throughput.py --device cuda:0 --sizes 6000 4000000 --precision mixed \
    --no-baseline --out $res --name throughput-cuda-unbonded-diag 2>&1 | tail -n 5
  pack
  ;;
visit)
  # issue 17, one visit at one commit: the CUDA suite, where a small bonded step goes, the
  # throughput tables in the default precision and float32, then the default job
  suite=$res/pytest-cuda-$MHWARP_COMMIT.txt
  timeout 300 python -m pytest -q -rs tests --device cuda:0 -p no:cacheprovider > $suite 2>&1
  echo "pytest rc=$?"; tail -n 14 $suite; pack
  for p in mixed float32; do
    timeout 60 python benchmarks/step_profile.py --device cuda:0 --particles 6000 --bonded --precision $p \
      --out $res 2>&1 | tail -n 9
  done
  timeout 60 python benchmarks/step_profile.py --device cuda:0 --particles 6000 --bonded --servo --out $res \
    2>&1 | tail -n 10; pack
  timeout 150 python benchmarks/throughput.py --device cuda:0 --sizes 6000 1000000 4000000 --bonded \
    --precision mixed float32 --no-baseline --out $res --name throughput-cuda-bonded 2>&1 | tail -n 8; pack
  ;;
visit2)
  # the second call of the visit (the machine still warm): unbonded tables, bandwidth, the job
  timeout 150 python benchmarks/throughput.py --device cuda:0 --sizes 6000 1000000 4000000 \
    --precision mixed float32 --out $res --name throughput-cuda 2>&1 | tail -n 10
  timeout 40 python benchmarks/bandwidth.py --device cuda:0 --out $res \
    --throughput $res/throughput-cuda.json $res/throughput-cuda-bonded.json 2>&1 | tail -n 14; pack
  timeout 120 python benchmarks/batch_throughput.py --device cuda:0 --particles 6000 --members 1 4 12 \
    --out $res --name batch-cuda 2>&1 | tail -n 6; pack
  timeout "${LIMIT:-200}" mhwarp run --device cuda:0 --output /tmp/job > $res/job.log 2>&1
  echo "job rc=$?"; tail -n 8 $res/job.log; cp /tmp/job/summary.json $res/job-summary.json 2>/dev/null; pack
  ;;
job)
  mhwarp run --device cuda:0 --output /tmp/job > $res/job.log 2>&1
  tail -n 25 $res/job.log; cp /tmp/job/summary.json $res/job-summary.json 2>/dev/null; pack
  ;;
esac
