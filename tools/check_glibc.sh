#!/usr/bin/env bash
# Fails unless BINARY needs at most glibc MAX (e.g. 2.31): reads the GLIBC_x.y versions of its
# dynamic symbols (readelf works on any architecture's ELF).
#   tools/check_glibc.sh target/aarch64-unknown-linux-gnu/release/teabud 2.31
set -euo pipefail
bin="$1"; max="$2"
need=$(readelf --dyn-syms --wide "$bin" | grep -o 'GLIBC_[0-9][0-9.]*' | sed 's/GLIBC_//' | sort -uV | tail -1)
[ -n "$need" ] || { echo "$bin: no GLIBC symbol versions found (not a dynamically linked glibc binary?)" >&2; exit 1; }
echo "$bin: needs GLIBC_$need (allowed: GLIBC_$max)"
if [ "$(printf '%s\n%s\n' "$need" "$max" | sort -V | tail -1)" != "$max" ]; then
    echo "$bin needs GLIBC_$need, newer than GLIBC_$max" >&2
    readelf --dyn-syms --wide "$bin" | grep -E "GLIBC_$need" | head -5 >&2
    exit 1
fi
