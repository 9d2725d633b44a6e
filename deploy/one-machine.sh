#!/usr/bin/env bash
# One machine, by hand: a ground server with its embedded router and 4 UAV nodes of 25 UAVs.
# (`rvsdrl launch` does the same and shows the monitor.) Stop everything with Ctrl-C.
# Uses the commands on PATH (pip install rvsdrl, or `source .venv/bin/activate` in a checkout).
set -euo pipefail
for cmd in ground-server uav-node rvsdrl; do
  command -v "$cmd" > /dev/null || { echo "error: $cmd is not on PATH (install rvsdrl first)" >&2; exit 2; }
done
HERE=$(cd "$(dirname "$0")" && pwd)
EP=tcp/127.0.0.1:7447
RUN=${RUN:-local}
OUT=${OUT:-runs/one-machine}
trap 'kill -INT $(jobs -p) 2>/dev/null; wait' INT TERM EXIT
ground-server --listen $EP --run-id "$RUN" --config "$HERE/run-small.toml" -o "$OUT/server" &
for i in 0 1 2 3; do
  uav-node --connect $EP --run-id "$RUN" --uav-ids $((25 * i))-$((25 * i + 24)) \
    --node-id node-$i -o "$OUT/node-$i" &
done
rvsdrl monitor --connect $EP --run-id "$RUN"
