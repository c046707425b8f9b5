#!/usr/bin/env bash
# Run the README's two commands in a fresh clone of this repository, as a new user would.
#   scripts/clean_clone_check.sh [DEST]      (default: a new temp folder)
# The committed state is what is tested: uncommitted changes are not in the clone.
set -euo pipefail
src=$(git -C "$(dirname "$0")" rev-parse --show-toplevel)
dest=${1:-$(mktemp -d /tmp/flexid-clone.XXXXXX)}
git clone --quiet "$src" "$dest"
cd "$dest"
echo "== clean clone at $dest ($(git log -1 --format='%h %s'))"
time make demo
time make test
