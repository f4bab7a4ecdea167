#!/usr/bin/env bash
# A robot driver at SCHED_OTHER next to a busy planner (issue 22): the
# example Python driver (daemon/examples/python_driver.py, gantry2, a reset
# every 7 s) and ndapd with planner.method = "ndap" and the shipped stale
# window (safety.stale_cycles = 50, 50 ms). Runs RUNS RUNs of RUN_S seconds
# each and reports, per RUN, the supervisor state, stale events and faults;
# `ndapctl check-driver` alone and during the first RUN; `ndapctl stats`
# (the planner latency says how busy the planner was) and the driver's
# summary. docs/operations.md, "Scheduling", has the numbers.
#
#   scripts/driver_sched.sh                          # shipped MPPI settings
#   MPPI_SAMPLES=1024 MPPI_ITERATIONS=4 scripts/driver_sched.sh   # replans longer than the period
#
# Needs `pip install iceoryx2==0.10.0` and the release binaries
# (`cargo build --release -p ndap-daemon --bins`). ndapd takes SCHED_FIFO for
# its servo thread where permitted; the driver stays at SCHED_OTHER.
set -u
RUNS=${RUNS:-10}
RUN_S=${RUN_S:-20}
INSTANCE=${INSTANCE:-driver-sched}
OUT=${OUT:-driver-sched}
BIN=${BIN:-${CARGO_TARGET_DIR:-target}/release}
MPPI_SAMPLES=${MPPI_SAMPLES:-256}
MPPI_ITERATIONS=${MPPI_ITERATIONS:-2}
root=$(pwd)
mkdir -p "$OUT"
cfg="$OUT/ndap.toml"
# The shipped config with the gantry2 profile, the NDAP planner, this
# instance, weights paths made absolute and the MPPI effort given.
sed -e 's/^profile = "panda7"/profile = "gantry2"/' \
    -e "s/^instance = \"default\"/instance = \"$INSTANCE\"/" \
    -e 's/^method = "dp"/method = "ndap"/' \
    -e "s|\"\\.\\./models/weights/|\"$root/models/weights/|" \
    -e "s/^samples = 256 /samples = $MPPI_SAMPLES /" \
    -e "s/^iterations = 2 /iterations = $MPPI_ITERATIONS /" \
    config/ndap.toml >"$cfg"
ctl() { "$BIN/ndapctl" --instance "$INSTANCE" "$@"; }
field() { python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))[sys.argv[2]])' "$@"; }

python3 daemon/examples/python_driver.py --instance "$INSTANCE" --start 0.1 0.1 \
    --reset-every 7 >"$OUT/driver.out" 2>"$OUT/driver.err" &
driver=$!
sleep 3
echo "driver: $(chrt -p $driver | head -1)"
echo "== check-driver, the driver alone"
ctl check-driver --config "$cfg" --seconds 5
echo "exit $?"

"$BIN/ndapd" --config "$cfg" --instance "$INSTANCE" >"$OUT/ndapd.out" 2>"$OUT/ndapd.err" &
daemon=$!
for _ in $(seq 1 120); do
    ctl status --json >"$OUT/status.json" 2>/dev/null && [ "$(field "$OUT/status.json" state)" = IDLE ] && break
    sleep 0.5
done
for t in /proc/$daemon/task/*; do
    echo "ndapd thread $(cat "$t/comm"): $(chrt -p "$(basename "$t")" | tr '\n' ' ')"
done
ctl stats --reset >/dev/null

faults=0
for r in $(seq 1 "$RUNS"); do
    ctl start push-t || echo "run $r: start refused"
    if [ "$r" = 1 ]; then
        ctl check-driver --config "$cfg" --seconds 10 --json >"$OUT/check_during_run.json"
        echo "check-driver during RUN: exit $? (report in $OUT/check_during_run.json)"
        sleep $((RUN_S > 10 ? RUN_S - 10 : 0))
    else
        sleep "$RUN_S"
    fi
    ctl status --json >"$OUT/status_$r.json"
    python3 - "$OUT/status_$r.json" "$r" <<'EOF'
import json, sys
s = json.load(open(sys.argv[1]))
print(f"run {sys.argv[2]}: {s['state']}, mode {s['mode']}, stale events {s['stale_events']}, "
      f"last fault {s['last_fault']}, rejected states {s['rejected_states']}, "
      f"episode changes {s['episode_changes']}")
EOF
    if [ "$(field "$OUT/status_$r.json" state)" = FAULT ]; then
        faults=$((faults + 1))
        ctl reset
    fi
    ctl stop >/dev/null
    sleep 2
done
echo "== stats"
ctl stats
kill -TERM $daemon
wait $daemon
kill -TERM $driver
wait $driver
echo "driver summary: $(cat "$OUT/driver.out")"
echo "RUNs that ended in FAULT: $faults of $RUNS"
