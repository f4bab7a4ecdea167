#!/bin/sh
# Robustness of NDAP and of the few-shot policy under ±10 % physics, one knob
# at a time and all together (docs/results.md, "Robustness to physics").
#
#   scripts/robustness.sh                          # 100 episodes per setting, seeds 1000..
#   TASK=insert-t SECONDS_PER_EPISODE=45 OUT=rob_it scripts/robustness.sh
#   EPISODES=20 METHODS=dp scripts/robustness.sh   # the policy alone, quickly
#   POLICY=models/weights/pusht_fewshot_dart_teacher.safetensors scripts/robustness.sh
#   DYNAMICS=dyn_dr.safetensors METHODS=ndap scripts/robustness.sh   # another dynamics model for MPPI
#
# Each setting runs, on the same seeds (so the same initial states in every
# row; only the physics differs), the shipped policy of the task (the
# config's planner.policy_weights, or `--task`'s default) twice:
#   - `dp`, the few-shot policy alone, from starts drawn in its own support
#     region R (`--region support`), the only place it is meant to work;
#   - `ndap`, from the full reset distribution (`--region reference`), so
#     MPPI on the learned dynamics brings the block into R first and the
#     planner meets the perturbed world too.
# The knobs whose default is 0 (friction) get an absolute range instead of
# ±10 % of zero; the centre of mass moves ±4.5 mm along the stem (10 % of
# its 45 mm distance from the block's origin).
set -eu
EPISODES=${EPISODES:-100}
SEED=${SEED:-1000}
THREADS=${THREADS:-2}
METHODS=${METHODS:-dp ndap}
TASK=${TASK:-push-t}
SECONDS_PER_EPISODE=${SECONDS_PER_EPISODE:-30}
POLICY=${POLICY:-}     # another policy file than the task's shipped one
DYNAMICS=${DYNAMICS:-} # another dynamics file than the config's
OUT=${OUT:-robustness}
NDAP=${NDAP:-${CARGO_TARGET_DIR:-target}/release/ndap}
mkdir -p "$OUT"

run() {
    name=$1
    shift
    for method in $METHODS; do
        case $method in
        dp) region="--region support" ;;
        ndap) region="--region reference --watch-region" ;;
        *) region="--region reference" ;;
        esac
        echo "== $name $method $*"
        # shellcheck disable=SC2086 # $region is two or three words
        "$NDAP" eval --task "$TASK" --method "$method" --episodes "$EPISODES" --seed "$SEED" \
            $region ${POLICY:+--policy "$POLICY"} ${DYNAMICS:+--dynamics "$DYNAMICS"} --seconds "$SECONDS_PER_EPISODE" --threads "$THREADS" \
            --label "$name-$method" --json "$OUT/$name-$method.json" "$@" \
            >"$OUT/$name-$method.txt" 2>"$OUT/$name-$method.log"
        # The summary table and the per-bucket rows.
        sed -n '/^label/,$p' "$OUT/$name-$method.txt"
    done
}

run nominal
run friction --perturb friction=0:0.1
run com --perturb com_mm=-4.5:4.5
run inertia --perturb inertia=0.9:1.1
run radius --perturb radius_mm=13.5:16.5
run servo --perturb servo_hz=54:66
run all --perturb friction=0:0.1,com_mm=-4.5:4.5,inertia=0.9:1.1,radius_mm=13.5:16.5,servo_hz=54:66
