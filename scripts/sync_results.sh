#!/usr/bin/env bash
# Bring a table's results back from a frozen checkout (scripts/frozen_checkout.sh) into this
# checkout and stage them, so that a long run's rows, run folder and checkpoints are committed
# as they fill (run folders are git-ignored, hence `git add -f`).
#
#   bash scripts/sync_results.sh FROZEN_DIR STEM [--into REPO]
#
# Copies FROZEN_DIR/benchmarks/results/STEM* (the table's CSV, tables, plots and STEM_run/)
# over REPO/benchmarks/results/ (default: this checkout), leaving out what must not be
# committed: atomic writes in flight (*.tmp), worker locks (*.lock) and a finished model's
# resume checkpoint (X.ckpt where X.pt exists). Then stages the copied paths.
set -euo pipefail
usage() { echo "usage: $0 FROZEN_DIR STEM [--into REPO]" >&2; exit 2; }
[ $# -eq 2 ] || [ $# -eq 4 ] || usage
frozen=$1; stem=$2
repo=$(cd "$(dirname "$0")/.." && pwd)
if [ $# -eq 4 ]; then
  [ "$3" = "--into" ] || usage
  repo=$(cd "$4" && pwd)
fi
case "$stem" in
  ""|*/*|*'*'*) echo "sync_results: STEM must be a file-name prefix, got '$stem'" >&2; exit 2 ;;
esac
src="$frozen/benchmarks/results"
dst="$repo/benchmarks/results"
[ -d "$src" ] || { echo "sync_results: FROZEN_DIR $frozen has no benchmarks/results" >&2; exit 1; }
[ -d "$dst" ] || { echo "sync_results: $repo has no benchmarks/results" >&2; exit 1; }
shopt -s nullglob
names=()
for p in "$src/$stem"*; do
  b=$(basename "$p")
  case "$b" in *.tmp|*.lock) continue ;; esac
  names+=("$b")
done
[ ${#names[@]} -gt 0 ] || { echo "sync_results: nothing matches $src/$stem*" >&2; exit 1; }
tar -C "$src" -cf - --exclude='*.tmp' --exclude='*.lock' "${names[@]}" | tar -C "$dst" -xf -
for b in "${names[@]}"; do
  [ -d "$dst/$b" ] || continue
  while IFS= read -r -d '' c; do
    [ -e "${c%.ckpt}.pt" ] && rm -f "$c"
  done < <(find "$dst/$b" -name '*.ckpt' -print0)
done
(cd "$repo" && git add -f -- "${names[@]/#/benchmarks/results/}")
echo "sync_results: ${#names[@]} path(s) of $stem* copied from $frozen and staged"
