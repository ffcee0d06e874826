#!/usr/bin/env bash
# The reconstruction quality table on the robot agent's own shape scans:
# `demine simulate` for the 11 seed scenarios, then the quality harness on its
# files (plain Wiener and the scikit-image Wiener beside the project's method).
# Extra arguments go to the harness (e.g. --no-skimage, --png DIR).
# POSITIONS=agent places the samples where the robot located them (its pose
# estimate, encoders and height map, as a live mission sends them) instead of
# where the coils truly were; SEED picks the simulator seed.
set -euo pipefail
cd "$(dirname "$0")/.."
dir=target/quality-inputs
mkdir -p "$dir"
cargo build --release --workspace --bin demine --example quality
for s in seed-I-0 seed-I-45 seed-I-90 seed-L-0 seed-L-45 seed-L-90 seed-C-0 seed-C-90 \
         seed-E-0 seed-E-90 seed-copper-loop; do
  ./target/release/demine simulate --scenario "$s" --out "$dir/$s.csv" --truth "$dir/$s.json" --seed "${SEED:-1}" \
    --positions "${POSITIONS:-truth}"
done
exec ./target/release/examples/quality --inputs "$dir" "$@"
