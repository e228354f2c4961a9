#!/usr/bin/env bash
# Bring a table's results back from a frozen checkout (scripts/frozen_checkout.sh) into this
# checkout and stage them, so that a long run's rows, run folder and checkpoints are committed
# as they fill (run folders are git-ignored, hence `git add -f`).
#
#   bash scripts/sync_results.sh FROZEN_DIR STEM [--into REPO] [--skip-busy]
#
# Copies FROZEN_DIR/benchmarks/results/STEM* (the table's CSV, tables, plots and STEM_run/)
# over REPO/benchmarks/results/ (default: this checkout), leaving out what must not be
# committed: atomic writes in flight (*.tmp), worker locks (*.lock) and a finished model's
# resume checkpoint (X.ckpt where X.pt exists). Then stages the copied paths.
#
# --skip-busy  also leaves out the run folders of cells a worker is training now (STEM_run/CELL/
#              whose CELL.lock a live process holds). A training cell's checkpoint (~7 MB for a
#              navigation cell) changes every chunk, so syncing it at every commit adds up: a
#              stop's commits are capped in size (512 MiB packed, 256 MiB of diffs) and one stop
#              was refused for it. Sync with --skip-busy as rows fill; sync busy cells once, at
#              the end of a session, so that the next one resumes from their checkpoints.
set -euo pipefail
usage() { echo "usage: $0 FROZEN_DIR STEM [--into REPO] [--skip-busy]" >&2; exit 2; }
[ $# -ge 2 ] || usage
frozen=$1; stem=$2; shift 2
repo=$(cd "$(dirname "$0")/.." && pwd)
skip_busy=0
while [ $# -gt 0 ]; do
  case "$1" in
    --into) [ $# -ge 2 ] || usage; repo=$(cd "$2" && pwd); shift 2 ;;
    --skip-busy) skip_busy=1; shift ;;
    *) usage ;;
  esac
done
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
excludes=(--exclude='*.tmp' --exclude='*.lock')
busy=()
if [ "$skip_busy" = 1 ]; then
  command -v flock >/dev/null || { echo "sync_results: --skip-busy needs flock(1)" >&2; exit 1; }
  for b in "${names[@]}"; do
    [ -d "$src/$b" ] || continue
    for l in "$src/$b"/*.lock; do
      [ -f "$l" ] && [ -d "${l%.lock}" ] || continue
      # held by a live worker (the benchmarks lock with flock(2), as flock(1) does)
      if ! flock -n "$l" true; then
        cell=$(basename "${l%.lock}")
        busy+=("$b/$cell")
        excludes+=(--exclude="$b/$cell")
      fi
    done
  done
fi
tar -C "$src" -cf - "${excludes[@]}" "${names[@]}" | tar -C "$dst" -xf -
for b in "${names[@]}"; do
  [ -d "$dst/$b" ] || continue
  while IFS= read -r -d '' c; do
    [ -e "${c%.ckpt}.pt" ] && rm -f "$c"
  done < <(find "$dst/$b" -name '*.ckpt' -print0)
done
(cd "$repo" && git add -f -- "${names[@]/#/benchmarks/results/}")
[ ${#busy[@]} -eq 0 ] || echo "sync_results: left out ${#busy[@]} busy cell(s): ${busy[*]}"
echo "sync_results: ${#names[@]} path(s) of $stem* copied from $frozen and staged"
