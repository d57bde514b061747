#!/usr/bin/env bash
# The onnxruntime backend of the aarch64 build against its tract backend, under qemu-aarch64
# (correctness only: emulated timings mean nothing). Run as root.
#
#   cargo build --target aarch64-unknown-linux-gnu --features onnxruntime --bin teabud
#   pip download onnxruntime==1.28.0 --platform manylinux_2_27_aarch64 --only-binary=:all: --no-deps -d W
#   (unzip the wheel's onnxruntime/capi/libonnxruntime.so.1.28.0)
#   tools/arm_onnxruntime_check.sh target/aarch64-unknown-linux-gnu/debug/teabud LIBONNXRUNTIME
#
# onnxruntime's CPU probe (cpuinfo) reads /proc/cpuinfo and finds the x86 host's, which it
# cannot parse, and crashes: in a private mount namespace an aarch64 /proc/cpuinfo (two
# Cortex-A76 cores) is bound over it. Every sample frame through both shipped models with
# both backends; every box must have its twin (IoU >= 0.99, score within 1e-3).
set -euo pipefail
ARM=$(realpath "$1")
LIB=$(realpath "$2")
cd "$(dirname "$0")/.."
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
core='BogoMIPS	: 48.00
Features	: fp asimd evtstrm aes pmull sha1 sha2 crc32 atomics fphp asimdhp cpuid asimdrdm lrcpc dcpop asimddp
CPU implementer	: 0x41
CPU architecture: 8
CPU variant	: 0x4
CPU part	: 0xd0b
CPU revision	: 1
'
printf 'processor\t: 0\n%s\nprocessor\t: 1\n%s\n' "$core" "$core" >"$OUT/cpuinfo"
unshare -m sh -c '
    mount --bind "$1/cpuinfo" /proc/cpuinfo
    for m in yolov5n-cbg-sim-352x288 yolov5n-cbg-field640; do
        for f in 000000 000001 000002 000003; do
            for b in tract onnxruntime; do
                qemu-aarch64 -L /usr/aarch64-linux-gnu "$2" detect "models/$m.onnx" \
                    "samples/field/$f.color.png" --json --conf 0.05 --backend "$b" \
                    --onnxruntime-library "$3" >"$1/$m.$f.$b.json" 2>/dev/null
            done
        done
    done' sh "$OUT" "$ARM" "$LIB"
python3 - "$OUT" <<'EOF'
import glob, json, sys

def iou(p, q):
    iw = max(0, min(p[2], q[2]) - max(p[0], q[0]))
    ih = max(0, min(p[3], q[3]) - max(p[1], q[1]))
    i = iw * ih
    return i / ((p[2] - p[0]) * (p[3] - p[1]) + (q[2] - q[0]) * (q[3] - q[1]) - i)

boxes, bad = 0, []
for t in sorted(glob.glob(f"{sys.argv[1]}/*.tract.json")):
    a = json.load(open(t))["detections"]
    b = json.load(open(t.replace(".tract.", ".onnxruntime.")))["detections"]
    if len(a) != len(b):
        bad.append(f"{t}: {len(a)} vs {len(b)} boxes")
        continue
    for d in a:
        twin = max(b, key=lambda e: iou(d["box"], e["box"]))
        if iou(d["box"], twin["box"]) < 0.99 or abs(d["score"] - twin["score"]) > 1e-3:
            bad.append(f"{t}: {d} vs {twin}")
    boxes += len(a)
if bad or boxes == 0:
    sys.exit("FAIL: " + "; ".join(bad[:5]) if bad else "FAIL: no boxes")
print(f"OK: {boxes} boxes, the same from tract and onnxruntime on aarch64 (qemu)")
EOF
