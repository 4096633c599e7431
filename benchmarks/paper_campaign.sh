#!/usr/bin/env bash
# The source paper's campaign at its size (issue 28): 6,000 disks, S_Hb = 0, 0.15, 0.24, 0.41
# at 0.5, 1 and 2 MPa, every setting at the defaults, on the CPU, over as many sessions as it
# takes. Runs go to OUT (outside the repository: checkpoints are large); every finished run's
# results.h5 and summary.json are copied into benchmarks/results/paper-campaign-6000/<run>/
# within a minute of finishing (commit them), and brought back into OUT at the next start,
# where `mhwarp campaign --resume` keeps them (their settings are checked) and goes on with
# the rest. Then: python benchmarks/findings.py OUT --name findings-cpu-6000.
#   OUT (default /tmp/paper-campaign-6000), WORKERS (2), SEEDS (1), PRESSURES, SATURATIONS,
#   SEED (the first specimen's seed; default the scene's), MHWARP (the mhwarp command; default:
#   mhwarp on PATH); PARTICLES, FINAL and KEEP only to try
#   the script on a small matrix
set -uo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out=${OUT:-/tmp/paper-campaign-6000}
keep=${KEEP:-$here/results/paper-campaign-6000}
mhwarp=${MHWARP:-mhwarp}
mkdir -p "$out" "$keep"
rm -rf "$keep"/*.partial  # (a copy cut short)
for run in "$keep"/S*; do  # runs finished in earlier sessions
  [ -f "$run/summary.json" ] || continue
  target="$out/$(basename "$run")"
  [ -f "$target/summary.json" ] && continue
  mkdir -p "$target"
  cp "$run/results.h5" "$target/results.h5.partial" && mv "$target/results.h5.partial" "$target/results.h5" \
    && cp "$run/summary.json" "$target/"
done
printf '[run]\noutput_vtk = false\n%s' "${SEED:+seed = $SEED
}" > "$out.toml"
keep_finished() {
  for run in "$out"/S*; do
    name=$(basename "$run")
    if [ -f "$run/summary.json" ] && [ ! -f "$keep/$name/summary.json" ]; then
      rm -rf "$keep/$name.partial" "$keep/$name"
      mkdir -p "$keep/$name.partial"
      cp "$run/results.h5" "$run/summary.json" "$keep/$name.partial/" && mv -T "$keep/$name.partial" "$keep/$name"
    fi
  done
}
$mhwarp campaign "$out.toml" --resume --output "$out" --workers "${WORKERS:-2}" --threads 1 \
  --seeds "${SEEDS:-1}" ${PARTICLES:+--particles $PARTICLES} ${FINAL:+--final-strain $FINAL} --saturations ${SATURATIONS:-0 0.15 0.24 0.41} --pressures ${PRESSURES:-5e5 1e6 2e6} &
campaign=$!
trap 'kill $campaign 2>/dev/null; wait $campaign; keep_finished; exit 143' INT TERM
while kill -0 $campaign 2>/dev/null; do keep_finished; sleep 60 & wait $!; done
wait $campaign; rc=$?
keep_finished
cp "$out"/campaign.md "$out"/campaign.h5 "$out"/campaign_*.png "$keep/" 2>/dev/null
echo "paper campaign rc=$rc; finished runs in $keep: $(ls -d "$keep"/S* 2>/dev/null | wc -l)"
exit $rc
