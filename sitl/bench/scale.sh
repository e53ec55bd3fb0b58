#!/bin/sh
# Usage: sitl/bench/scale.sh [seconds] — runs 100 vehicles pinned to one CPU core, prints the
# binary's STATS lines (achieved physics rate per vehicle, process CPU %) and /usr/bin/time.
set -e
SECS=${1:-20}
BIN=${SWARM_SITL_BIN:-target/release/swarm-sitl}
DIR=$(dirname "$0")
taskset -c 0 "$BIN" --config "$DIR/scale100.toml" --any-port --stats 5 >/dev/null &
PID=$!
sleep "$SECS"
kill -INT $PID
wait $PID
