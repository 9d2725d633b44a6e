#!/usr/bin/env bash
# One machine, by hand: a ground server with its embedded router and 4 UAV nodes of 25 UAVs.
# (`rvsdrl launch` does the same and shows the monitor.) Stop everything with Ctrl-C.
set -euo pipefail
cd "$(dirname "$0")/.."
EP=tcp/127.0.0.1:7447
RUN=${RUN:-local}
OUT=${OUT:-runs/one-machine}
trap 'kill -INT $(jobs -p) 2>/dev/null; wait' INT TERM EXIT
.venv/bin/ground-server --listen $EP --run-id "$RUN" --config deploy/run-small.toml -o "$OUT/server" &
for i in 0 1 2 3; do
  .venv/bin/uav-node --connect $EP --run-id "$RUN" --uav-ids $((25 * i))-$((25 * i + 24)) \
    --node-id node-$i -o "$OUT/node-$i" &
done
.venv/bin/rvsdrl monitor --connect $EP --run-id "$RUN"
