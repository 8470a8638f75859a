#!/bin/bash
# Runs `stackpick bench pipeline` alternately with two builds, in the same minutes, and prints
# each run's frame-to-plan quantiles: scripts/bench-alternate.sh OLD_BIN NEW_BIN [ROUNDS] [WALLS]
set -euo pipefail
old=$1 new=$2 rounds=${3:-3} walls=${4:-20}
out=$(mktemp -d)
for i in $(seq "$rounds"); do
  for b in old new; do
    bin=${!b}
    "$bin" bench pipeline --walls "$walls" --seed 21 --json > "$out/$b-$i.json"
    python3 -c "import json,sys; d=json.load(open(sys.argv[1])); q=d['frame_to_plan_ms']; print(sys.argv[2], sys.argv[3], d['orders'], 'orders: p50 %.1f ms, p99 %.1f ms, replay %.2fx' % (q['p50'], q['p99'], d['replay_speed_vs_recording']))" "$out/$b-$i.json" "$b" "$i"
  done
done
