#!/bin/sh
# Installs (or with --uninstall removes) teabud as a systemd service.
#
#   sudo deploy/install.sh [--binary PATH] [--model PATH]      # install and enable
#   sudo deploy/install.sh --uninstall                          # remove (config and state kept)
#   DESTDIR=/tmp/root deploy/install.sh --no-systemctl         # dry run into a staging root
#
# Puts the binary in /usr/local/bin, the model and the sample recording in
# /usr/local/share/teabud, the config in /etc/teabud/teabud.toml (kept if present), the unit
# in /etc/systemd/system, the RealSense udev rules in /etc/udev/rules.d, and creates the
# `teabud` system user. docs/deploy.md explains each step.
set -eu

here=$(cd "$(dirname "$0")/.." && pwd)
root=${DESTDIR:-}
binary="$here/target/aarch64-unknown-linux-gnu/release/teabud"
model="$here/models/yolov5n-cbg-sim-352x288.onnx"
systemctl=yes
action=install
while [ $# -gt 0 ]; do
    case "$1" in
        --binary) binary=$2; shift 2 ;;
        --model) model=$2; shift 2 ;;
        --no-systemctl) systemctl=no; shift ;;
        --uninstall) action=uninstall; shift ;;
        -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
        *) echo "install.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done

if [ "$action" = uninstall ]; then
    if [ "$systemctl" = yes ]; then
        systemctl disable --now teabud.service 2>/dev/null || true
    fi
    rm -f "$root/usr/local/bin/teabud" "$root/etc/systemd/system/teabud.service" \
          "$root/etc/udev/rules.d/99-realsense-libusb.rules"
    rm -rf "$root/usr/local/share/teabud" "$root/usr/local/share/doc/teabud"
    if [ "$systemctl" = yes ]; then systemctl daemon-reload; fi
    echo "teabud removed (kept: $root/etc/teabud, $root/var/lib/teabud, the teabud user)"
    exit 0
fi

[ -x "$binary" ] || { echo "install.sh: no binary at $binary (cargo build --release --target aarch64-unknown-linux-gnu, or --binary PATH)" >&2; exit 1; }
[ -f "$model" ] || { echo "install.sh: no model at $model (--model PATH)" >&2; exit 1; }

install -d "$root/usr/local/bin" "$root/usr/local/share/teabud/models" "$root/etc/teabud" \
    "$root/etc/systemd/system" "$root/etc/udev/rules.d" "$root/usr/local/share/doc/teabud" \
    "$root/var/lib/teabud"
install -m 0755 "$binary" "$root/usr/local/bin/teabud"
install -m 0644 "$model" "$root/usr/local/share/teabud/models/$(basename "$model")"
cp -r "$here/samples/field" "$root/usr/local/share/teabud/"
install -m 0644 "$here/deploy/teabud.service" "$root/etc/systemd/system/teabud.service"
install -m 0644 "$here/deploy/99-realsense-libusb.rules" "$root/etc/udev/rules.d/99-realsense-libusb.rules"
install -m 0644 "$here/docs/deploy.md" "$here/docs/output.md" "$root/usr/local/share/doc/teabud/"
if [ ! -f "$root/etc/teabud/teabud.toml" ]; then
    # The documented default, pointed at the installed model, reading the camera: a robot
    # never sends poses from a recording unless its config asks for one (the sample is
    # installed for `input = "recording"` trials, played once).
    sed -e "s|^model = .*|model = \"/usr/local/share/teabud/models/$(basename "$model")\"|" \
        -e "s|^input = .*|input = \"camera\"|" \
        -e "s|^recording = .*|recording = \"/usr/local/share/teabud/field\"|" \
        "$here/deploy/teabud.toml" > "$root/etc/teabud/teabud.toml"
fi
# Check the config with the installed binary when it runs here (not for a cross-built one).
if "$root/usr/local/bin/teabud" --version >/dev/null 2>&1; then
    "$root/usr/local/bin/teabud" config --check "$root/etc/teabud/teabud.toml" >/dev/null \
        || { echo "install.sh: $root/etc/teabud/teabud.toml does not validate" >&2; exit 1; }
fi

if [ "$systemctl" = yes ]; then
    id teabud >/dev/null 2>&1 || useradd --system --home /var/lib/teabud --shell /usr/sbin/nologin teabud
    getent group plugdev >/dev/null || groupadd --system plugdev
    chown teabud:teabud /var/lib/teabud
    udevadm control --reload-rules 2>/dev/null && udevadm trigger 2>/dev/null || true
    systemctl daemon-reload
    systemctl enable --now teabud.service
    echo "teabud installed and started: systemctl status teabud; journalctl -u teabud -f"
else
    echo "teabud staged under ${root:-/} (no systemctl)"
fi
