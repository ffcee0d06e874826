#!/usr/bin/env bash
# The demo minefield's five seed-shaped targets (M4, C8, C1, C2, C6), each alone on the
# demo's ground and scanned head-on by the robot agent (`demine simulate` on
# sim/scenarios/demo-ground/), scored by the quality harness: what the demo's shapes
# can reach when placement costs nothing. SEED picks the simulator seed; POSITIONS=agent
# places the samples where the robot located them. Extra arguments go to the harness.
set -euo pipefail
cd "$(dirname "$0")/.."
dir=target/demo-ground-inputs
mkdir -p "$dir"
cargo build --release --workspace --bin demine --example quality
# The harness reads its cases by the seed scenarios' names: each target is filed under
# the seed shape it carries.
declare -A as=([M4]=seed-L-0 [C8]=seed-L-90 [C1]=seed-I-0 [C2]=seed-copper-loop [C6]=seed-E-0)
ious=()
for t in M4 C8 C1 C2 C6; do
  n=${as[$t]}
  ./target/release/demine simulate --scenario "sim/scenarios/demo-ground/seed-demo-$t.toml" \
    --out "$dir/$n.csv" --truth "$dir/$n.json" --seed "${SEED:-1}" --positions "${POSITIONS:-truth}"
  row=$(./target/release/examples/quality --no-skimage --inputs "$dir" --only "$n" "$@" | grep "| best")
  iou=$(echo "$row" | awk -F'|' '{gsub(/ /, "", $4); print $4}')
  echo "$t: $row"
  ious+=("$iou")
done
printf '%s\n' "${ious[@]}" | awk '{ s += $1 } END { printf "mean IoU of the five: %.3f\n", s / NR }'
