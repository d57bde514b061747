#!/usr/bin/env bash
# Per-stage cost of the aarch64 build, in instructions counted under qemu-aarch64 (qemu's own
# `insn` plugin), and the time it would take on ARM controller cores (docs/deploy.md).
#
#   tools/arm_estimate.sh ARM_BINARY LIBINSN_SO [X86_BINARY]
#
# ARM_BINARY: the aarch64 release build (`cargo zigbuild --release --target
# aarch64-unknown-linux-gnu.2.31`). LIBINSN_SO: qemu's tests/plugin/insn.c built against
# the installed qemu's source (Debian: `apt-get source qemu`, then `gcc -O2 -shared -fPIC
# -Iinclude/qemu $(pkg-config --cflags glib-2.0) tests/plugin/insn.c -o libinsn.so
# $(pkg-config --libs glib-2.0)`). X86_BINARY (optional): the x86_64 release build, for the
# same counts under valgrind's callgrind beside its measured time.
#
# Each stage is the difference of two runs of a single-threaded command that differ only in
# how often they do the stage, so start-up and model loading cancel:
#   detection  `detect MODEL IMAGE --repeat 6` - `--repeat 2`: 4 x (an inference + a whole
#              one-view detection), halved: one view (the letterbox and decoding are ~1 %)
#   extraction `cloud extract DEPTH --box B --repeat 41` - `--repeat 1`: 40 boxes
#   pose       `eval-pose DIR --methods opvsm --limit 21` - `--limit 1`: 20 clouds of 800
#              points at most, 2 mm noise (the set's generator: `synth clouds --seed 1000`)
# The counts are exact and repeatable; the time is counts / (IPC x clock), with the IPC range
# below: that range is the estimate's uncertainty.
set -euo pipefail
ARM=$1
PLUGIN=$2
X86=${3:-}
cd "$(dirname "$0")/.."
MODEL=models/yolov5n-cbg-sim-352x288.onnx
IMAGE=samples/field/000001.color.png
DEPTH=samples/field/000002.depth.png
BOX=443,407,567,477
SET=$(mktemp -d)
trap 'rm -rf "$SET"' EXIT
"${X86:-$ARM}" synth clouds "$SET" --n 21 --seed 1000 --noise 2 >/dev/null 2>&1 ||
    qemu-aarch64 -L /usr/aarch64-linux-gnu "$ARM" synth clouds "$SET" --n 21 --seed 1000 --noise 2 >/dev/null

# Guest instructions of one command under qemu-aarch64.
arm_count() {
    local log
    log=$(mktemp)
    qemu-aarch64 -L /usr/aarch64-linux-gnu -plugin "$PLUGIN",inline=on -d plugin -D "$log" \
        "$ARM" "$@" >/dev/null 2>&1
    grep -o 'insns: [0-9]*' "$log" | awk '{print $2}'
    rm -f "$log"
}

# x86 instructions of one command under callgrind (exact, whatever the machine's load).
x86_count() {
    local out
    out=$(mktemp)
    valgrind --tool=callgrind --callgrind-out-file="$out" "$X86" "$@" >/dev/null 2>&1
    awk '/^summary:/ {print $2}' "$out"
    rm -f "$out"
}

stage() { # name, divisor, count command for the long run, for the short run
    local name=$1 div=$2 counter=$3
    shift 3
    local long short
    IFS='|' read -r -a L <<<"$1"
    IFS='|' read -r -a S <<<"$2"
    long=$($counter "${L[@]}")
    short=$($counter "${S[@]}")
    echo "$name $(( (long - short) / div ))"
}

run_stages() {
    local counter=$1
    stage detection 8 "$counter" "detect|$MODEL|$IMAGE|--repeat|6" "detect|$MODEL|$IMAGE|--repeat|2"
    stage extraction 40 "$counter" \
        "cloud|extract|$DEPTH|--camera|samples/field/camera.json|--box|$BOX|--repeat|41" \
        "cloud|extract|$DEPTH|--camera|samples/field/camera.json|--box|$BOX|--repeat|1"
    stage pose 20 "$counter" "eval-pose|$SET|--methods|opvsm|--limit|21" "eval-pose|$SET|--methods|opvsm|--limit|1"
}

echo "aarch64 instructions per unit (qemu-aarch64 insn plugin):"
ARM_COUNTS=$(run_stages arm_count)
echo "$ARM_COUNTS"
if [ -n "$X86" ]; then
    echo "x86_64 instructions per unit (callgrind):"
    run_stages x86_count
fi

# Controller cores: clock (GHz) as shipped; IPC from 1.0 (branchy code, cache misses) to 2.5
# (dense NEON kernels), the range these out-of-order cores reach on such work.
echo
echo "| stage | aarch64 instructions | Cortex-A78AE 2.2 GHz (Jetson AGX Orin), ms | Cortex-A78AE 1.5 GHz (Orin Nano), ms | Cortex-A76 2.4 GHz (RK3588), ms |"
echo "|---|---|---|---|---|"
echo "$ARM_COUNTS" | while read -r name n; do
    awk -v name="$name" -v n="$n" 'BEGIN {
        printf "| %s | %.1f M |", name, n / 1e6
        split("2.2 1.5 2.4", ghz, " ")
        for (i = 1; i <= 3; i++) {
            hi = n / (1.0 * ghz[i] * 1e9) * 1e3; lo = n / (2.5 * ghz[i] * 1e9) * 1e3
            printf " %.1f-%.1f |", lo, hi
        }
        printf "\n"
    }'
done
