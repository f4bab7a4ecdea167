#!/bin/sh
# Robustness of NDAP and of the few-shot policy under ±10 % physics, one knob
# at a time and all together (docs/results.md, "Robustness to physics").
#
#   scripts/robustness.sh                 # 20 episodes per setting, seeds 1000..
#   EPISODES=100 OUT=/tmp/rob scripts/robustness.sh
#   METHODS=dp EPISODES=50 scripts/robustness.sh   # the policy alone
#
# Each setting is one `ndap eval --method dp,ndap` on the same seeds, so the
# initial states are the same in every row; only the physics differs. The
# policy is the few-shot DART teacher (the one that succeeds at all, see
# docs/results.md), from starts drawn in its own support region R. The
# knobs whose default is 0 (friction) get an absolute range instead of ±10 %
# of zero; the centre of mass moves ±4.5 mm along the stem (10 % of its 45 mm
# distance from the block's origin).
set -eu
EPISODES=${EPISODES:-20}
SEED=${SEED:-1000}
THREADS=${THREADS:-2}
METHODS=${METHODS:-dp,ndap}
SECONDS_PER_EPISODE=${SECONDS_PER_EPISODE:-30}
POLICY=${POLICY:-models/weights/pusht_fewshot_dart_teacher.safetensors}
REGION=${REGION:-support}
OUT=${OUT:-robustness}
NDAP=${NDAP:-${CARGO_TARGET_DIR:-target}/release/ndap}
mkdir -p "$OUT"

run() {
    name=$1
    shift
    echo "== $name $*"
    "$NDAP" eval --method "$METHODS" --episodes "$EPISODES" --seed "$SEED" \
        --policy "$POLICY" --region "$REGION" --seconds "$SECONDS_PER_EPISODE" \
        --threads "$THREADS" --label "$name" --json "$OUT/$name.json" "$@" \
        >"$OUT/$name.txt" 2>"$OUT/$name.log"
    # The summary table and the per-bucket rows.
    sed -n '/^label/,$p' "$OUT/$name.txt"
}

run nominal
run friction --perturb friction=0:0.1
run com --perturb com_mm=-4.5:4.5
run inertia --perturb inertia=0.9:1.1
run radius --perturb radius_mm=13.5:16.5
run servo --perturb servo_hz=54:66
run all --perturb friction=0:0.1,com_mm=-4.5:4.5,inertia=0.9:1.1,radius_mm=13.5:16.5,servo_hz=54:66
