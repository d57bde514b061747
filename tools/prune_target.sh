#!/usr/bin/env bash
# Keeps a cached cargo target directory from growing without bound across CI runs: every
# rebuild of a test binary leaves the old one (`deps/NAME-HASH`, often 50-200 MB) behind,
# and incremental state piles up. Removes the incremental directories and, in each `deps`
# directory, every test/bench executable but the newest four of each name (with its `.d`
# file): one name can have several live builds (library and binary tests, with and without
# a feature).
# Libraries (.rlib/.rmeta) are left alone: several hashes of one crate can be live at once.
# Usage: tools/prune_target.sh TARGET_DIR
set -euo pipefail
dir="${1:?usage: prune_target.sh TARGET_DIR}"
[ -d "$dir" ] || exit 0
before=$(du -sm "$dir" | cut -f1)
find "$dir" -maxdepth 3 -type d -name incremental -prune -exec rm -rf {} +
while IFS= read -r deps; do
    # Executables named NAME-<16 hex>, newest first; all but the first four of each NAME go.
    find "$deps" -maxdepth 1 -type f -perm -u+x -regextype posix-extended \
        -regex '.*/[A-Za-z0-9_]+-[0-9a-f]{16}' -printf '%T@ %p\n' |
        sort -rn | awk '{ p = $2; n = p; sub(/-[0-9a-f]+$/, "", n); if (seen[n]++ >= 4) print p }' |
        while IFS= read -r stale; do rm -f "$stale" "$stale.d"; done
done < <(find "$dir" -maxdepth 3 -type d -name deps)
after=$(du -sm "$dir" | cut -f1)
echo "target cache $dir: ${before} MiB -> ${after} MiB"
