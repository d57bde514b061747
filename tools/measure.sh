#!/usr/bin/env bash
# Reruns the commands behind the figures of docs/measurements.md and keeps their output.
#
#   tools/measure.sh [service|pose|replay|track|extract|scene|verify|detect ..]   # none: all areas
#
# Environment: TEABUD (default target/release/teabud, built with `cargo build --release
# --locked` when missing), OUT (default target/teabud-measure: one log per figure, and the
# soak plots), WORK (default $OUT/data: the synthetic sets it makes). It does not edit the
# docs: compare the logs with docs/measurements.md and copy what changed (the plots too:
# $OUT/soak.svg, $OUT/soak-live.svg for docs/). The service and detect areas time things:
# run them on a quiet machine. Needs python3 for the service and pose areas.
set -euo pipefail

cd "$(dirname "$0")/.."
OUT=${OUT:-target/teabud-measure}
WORK=${WORK:-$OUT/data}
if [ -z "${TEABUD:-}" ]; then
    TEABUD=target/release/teabud
    [ -x "$TEABUD" ] || cargo build --release --locked
fi
[ -x "$TEABUD" ] || { echo "measure.sh: no teabud binary at $TEABUD" >&2; exit 2; }
mkdir -p "$OUT" "$WORK"
MODEL=models/yolov5n-cbg-sim-352x288.onnx
IMAGE=samples/field/000001.color.png

# run NAME CMD..: runs CMD, keeping stdout and stderr in $OUT/NAME.log.
run() {
    local name=$1
    shift
    echo "== $name: $*"
    "$@" >"$OUT/$name.log" 2>&1 || { echo "measure.sh: $name failed, see $OUT/$name.log" >&2; return 1; }
    tail -n 25 "$OUT/$name.log"
}

# scene DIR SEED [ARGS..]: a synthetic tea-field recording, made once.
scene() {
    local dir=$1 seed=$2
    shift 2
    [ -f "$dir/gt.json" ] || "$TEABUD" synth scene "$dir" --frames 6 --seed "$seed" "$@" >/dev/null
}

# clouds DIR SEED NOISE [ARGS..]: 500 synthetic bud clouds with ground truth, made once.
clouds() {
    local dir=$1 seed=$2 noise=$3
    shift 3
    [ -f "$dir/gt.json" ] || "$TEABUD" synth clouds "$dir" --n 500 --seed "$seed" --noise "$noise" "$@" >/dev/null
}

service() {
    for i in 1 2 3; do
        run "service-live-15fps-$i" python3 tools/soak.py "$TEABUD" samples/field --loop 75 --fps 15
    done
    run service-live-1200 python3 tools/soak.py "$TEABUD" samples/field --loop 300 --fps 15 --svg "$OUT/soak-live.svg"
    run service-lossless python3 tools/soak.py "$TEABUD" samples/field --loop 50 --svg "$OUT/soak.svg"
    for s in 700 701 702; do scene "$WORK/rec$s" "$s"; done
    run service-pose-cost python3 tools/pose_cost.py "$TEABUD" samples/field "$WORK/rec700" "$WORK/rec701" "$WORK/rec702"
}

pose() {
    clouds "$WORK/clouds1000" 1000 1
    clouds "$WORK/clouds2000" 2000 2
    clouds "$WORK/tilted3000" 3000 1 --tilt-min-deg 25 --tilt-max-deg 45
    clouds "$WORK/tilted3001" 3001 2 --tilt-min-deg 25 --tilt-max-deg 45
    local methods=pca,opvsm-paper,opvsm-geo,opvsm-geo-junction,opvsm
    run pose-1mm "$TEABUD" eval-pose "$WORK/clouds1000" --methods "$methods"
    run pose-2mm "$TEABUD" eval-pose "$WORK/clouds2000" --methods "$methods"
    for d in clouds1000 clouds2000 tilted3000 tilted3001; do
        run "pose-measured-up-$d" "$TEABUD" eval-pose "$WORK/$d" --up-from-gt --budget-ms 1000 --methods opvsm
    done
    # The tail: seen from above, 2 mm noise, 10-40 % of the shoot hidden (times: a quiet machine).
    clouds "$WORK/above4200" 4200 2 --elevation-min-deg 60 --elevation-max-deg 90 --occlusion-min 0.1 --occlusion-max 0.4
    for set in "above4200 --up-from-gt" "above4200" "clouds2000"; do
        read -r d up <<<"$set"
        local name="pose-tail-$d${up:+-measured-up}"
        run "$name" "$TEABUD" eval-pose "$WORK/$d" --methods opvsm $up --per-cloud "$OUT/$name.jsonl"
        run "$name-by-fits" python3 tools/pose_tail.py "$OUT/$name.jsonl"
    done
}

replay() {
    run replay-sample "$TEABUD" eval-replay samples/field
    for s in 500 501 502 503 504 505 600 601 602 603 604 605 700 701 702 703 704 705; do
        scene "$WORK/rec$s" "$s"
        run "replay-$s" "$TEABUD" eval-replay "$WORK/rec$s" --json
    done
    for s in 900 901 902 903 904 905; do
        scene "$WORK/held$s" "$s" --every 8 --style held-out
        run "replay-held-out-$s" "$TEABUD" eval-replay "$WORK/held$s" --json
    done
}

# Tracking needs recordings long enough for tracks to matter: 30 frames, the camera moving.
track() {
    for s in 3001 3002 3003 3004 3005; do
        [ -f "$WORK/track$s/gt.json" ] || "$TEABUD" synth scene "$WORK/track$s" --frames 30 --seed "$s" >/dev/null
        run "track-$s" "$TEABUD" eval-replay "$WORK/track$s" --json
        run "track-truth-$s" "$TEABUD" eval-replay "$WORK/track$s" --json --detector truth
    done
}

extract() {
    run extract-1mm "$TEABUD" eval-extract --scenes 500 --seed 1
    run extract-1mm-truth-box "$TEABUD" eval-extract --scenes 500 --seed 1 --truth-box
    run extract-2mm "$TEABUD" eval-extract --scenes 500 --seed 2 --noise 2
}

scene_area() {
    run scene-10 "$TEABUD" eval-scene --budget-ms 1000
    run scene-20-1mm "$TEABUD" eval-scene --recordings 20 --seed 1 --budget-ms 1000
    run scene-20-2mm "$TEABUD" eval-scene --recordings 20 --seed 100 --noise 2 --budget-ms 1000
}

verify() {
    run verify-1mm "$TEABUD" eval-verify --seed 500 --recordings 6 --frames 4
    run verify-2mm "$TEABUD" eval-verify --seed 500 --recordings 6 --frames 4 --noise 2
    run verify-held-out "$TEABUD" eval-verify --seed 900 --recordings 6 --frames 4 --style held-out
}

detect() {
    run detect-one-view "$TEABUD" detect "$MODEL" "$IMAGE" --repeat 30
    run detect-mirror "$TEABUD" detect "$MODEL" "$IMAGE" --repeat 30 --mirror
}

areas=("$@")
[ ${#areas[@]} -gt 0 ] || areas=(service pose replay track extract scene verify detect)
for a in "${areas[@]}"; do
    case $a in
        service | pose | replay | track | extract | verify | detect) "$a" ;;
        scene) scene_area ;;
        *) echo "measure.sh: unknown area '$a' (service, pose, replay, track, extract, scene, verify, detect)" >&2; exit 2 ;;
    esac
done
echo "logs in $OUT"
