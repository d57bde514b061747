#!/usr/bin/env bash
# Makes a linkable librealsense2 from the pyrealsense2 wheel (PyPI), for building and testing
# teabud's `realsense` feature without a camera or a system librealsense (CI):
#
#   tools/realsense_from_wheel.sh DEST
#   PKG_CONFIG_PATH=DEST/lib/pkgconfig LD_LIBRARY_PATH=DEST/lib cargo test --features realsense
#
# The wheel's extension module pyrealsense2.cpython-*.so is librealsense built statically into
# a pybind11 module: it exports the whole C API (rs2_*). It is copied to DEST/lib as
# librealsense2.so.X.Y with the soname librealsense2.so.X.Y, a NEEDED entry for libpython (the
# pybind11 half refers to Python's C API; it is never called from Rust, but the linker wants
# every symbol resolved) and an rpath to DEST/lib and libpython's directory; a realsense2.pc
# with the wheel's librealsense version is written to DEST/lib/pkgconfig.
#
# No C headers are needed: realsense-sys ships pre-generated bindings (it runs bindgen only
# with its `buildtime-bindgen` feature, which teabud does not enable). realsense-sys 2.56.5's
# bindings were made from librealsense 2.56.5; librealsense accepts a runtime of the same
# major and a minor version >= the compiled one, so the newest wheel, 2.59.1, is taken: it is
# the version the test fixtures were made with (tools/make_realsense_fixtures.py), and its
# align block is the one teabud's software alignment equals bit for bit (2.56.5's differs in
# a third of the pixels of the D435 recording). Override with PYREALSENSE2_VERSION=...
#
# Needs python3 with pip, a shared libpython of the same version (Debian: libpython3.N), and
# patchelf; on Debian, as root, the missing ones are installed with apt-get.
set -euo pipefail

DEST=${1:?usage: $0 DEST}
VERSION=${PYREALSENSE2_VERSION:-2.59.1.11053}
PY=${PYTHON:-python3}

SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
apt_install() {
    command -v apt-get >/dev/null || { echo "$0: need $*, and apt-get is not here" >&2; exit 1; }
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "$@"
}

need=()
command -v patchelf >/dev/null || need+=(patchelf)
command -v "$PY" >/dev/null || need+=(python3)
"$PY" -m pip --version >/dev/null 2>&1 || need+=(python3-pip)
[ ${#need[@]} -eq 0 ] || apt_install "${need[@]}"

# libpython: the shared library of the interpreter whose wheel we take.
read -r PYVER LIBDIR SONAME MULTIARCH < <("$PY" -c '
import sys, sysconfig as s
print("%d.%d" % sys.version_info[:2], s.get_config_var("LIBDIR"),
      s.get_config_var("INSTSONAME") or "-", s.get_config_var("MULTIARCH") or "-")')
find_libpython() {
    for d in "$LIBDIR" "/usr/lib/$MULTIARCH" /usr/lib /usr/local/lib; do
        for f in "$d/$SONAME" "$d/libpython$PYVER.so.1.0"; do
            [ -f "$f" ] && { echo "$f"; return 0; }
        done
    done
    return 1
}
LIBPYTHON=$(find_libpython) || { apt_install "libpython$PYVER"; LIBPYTHON=$(find_libpython); } || {
    echo "$0: no shared libpython$PYVER found (a static-only Python?)" >&2; exit 1; }
PYLIBDIR=$(dirname "$LIBPYTHON")

WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
"$PY" -m pip download -q --no-deps --only-binary=:all: -d "$WORK" "pyrealsense2==$VERSION"
WHEEL=$(ls "$WORK"/pyrealsense2-*.whl)
"$PY" -m zipfile -e "$WHEEL" "$WORK/x"
MODULE=$(ls "$WORK"/x/pyrealsense2/pyrealsense2.cpython-*.so)

# The library's version from the wheel's file name (2.56.5.9235 -> 2.56.5).
RSVER=$(basename "$WHEEL" | sed -E 's/^pyrealsense2-([0-9]+\.[0-9]+\.[0-9]+).*/\1/')
MAJMIN=${RSVER%.*}
nm -D --defined-only "$MODULE" > "$WORK/symbols"
grep -q ' T rs2_create_context$' "$WORK/symbols" || {
    echo "$0: $MODULE does not export librealsense's C API" >&2; exit 1; }

mkdir -p "$DEST/lib/pkgconfig"
DEST=$(cd "$DEST" && pwd)
LIB="$DEST/lib/librealsense2.so.$MAJMIN"
cp "$MODULE" "$LIB"
chmod u+w "$LIB"
patchelf --set-soname "librealsense2.so.$MAJMIN" "$LIB"
patchelf --add-needed "$(basename "$LIBPYTHON")" "$LIB"
patchelf --set-rpath "$DEST/lib:$PYLIBDIR" "$LIB"
ln -sf "librealsense2.so.$MAJMIN" "$DEST/lib/librealsense2.so"

cat > "$DEST/lib/pkgconfig/realsense2.pc" <<EOF
prefix=$DEST
libdir=\${prefix}/lib
includedir=\${prefix}/include

Name: realsense2
Description: Intel(R) RealSense(tm) Cross Platform API (from the pyrealsense2 $VERSION wheel; no headers)
Version: $RSVER
URL: https://github.com/IntelRealSense/librealsense
Libs: -L\${libdir} -lrealsense2
Cflags: -I\${includedir}
EOF
mkdir -p "$DEST/include"
echo "librealsense2 $RSVER: $LIB (NEEDED $(basename "$LIBPYTHON"), rpath $DEST/lib:$PYLIBDIR)"
