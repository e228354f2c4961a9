#!/usr/bin/env bash
# A checkout of this repository at one commit, with its own .venv, to rerun or resume a results
# cell at the code that produced it (every results row records its commit and code hash, and the
# benchmarks refuse to mix rows of other code into one table).
#
#   bash scripts/frozen_checkout.sh COMMIT DIR [--venv-from REPO | --no-setup]
#
# --venv-from REPO  copy REPO/.venv instead of installing (offline, seconds): the editable
#                   install's paths are rewritten to DIR; bytecode is left alone and rebuilt
# --no-setup        check out only
# Then copy the table's committed run folder (benchmarks/results/<table>_run/, and the table's
# CSV) from the current checkout into DIR and run the table's command there: it resumes.
set -euo pipefail
usage() { echo "usage: $0 COMMIT DIR [--venv-from REPO | --no-setup]" >&2; exit 2; }
[ $# -ge 2 ] || usage
commit=$1; dir=$2; mode=${3:-setup}
src=$(cd "$(dirname "$0")/.." && pwd)
case "$mode" in
  setup|--no-setup) ;;
  --venv-from) [ $# -eq 4 ] || usage; venv_from=$(cd "$4" && pwd) ;;
  *) usage ;;
esac
if [ -e "$dir" ]; then
  echo "frozen_checkout: DIR $dir exists; choose a new folder" >&2; exit 1
fi
if ! git -C "$src" rev-parse -q --verify "$commit^{commit}" >/dev/null; then
  echo "frozen_checkout: COMMIT $commit is not a commit of $src" >&2; exit 1
fi
git clone -q "$src" "$dir"
git -C "$dir" checkout -q --detach "$commit"
dir=$(cd "$dir" && pwd)
case "$mode" in
  --no-setup) ;;
  --venv-from)
    [ -x "$venv_from/.venv/bin/python" ] || { echo "frozen_checkout: no $venv_from/.venv" >&2; exit 1; }
    cp -a "$venv_from/.venv" "$dir/.venv"
    # text files only: sed over compiled bytecode corrupts it
    grep -rlI --exclude='*.pyc' "$venv_from" "$dir/.venv" | xargs -r sed -i "s#$venv_from#$dir#g"
    ;;
  setup) bash "$dir/scripts/setup.sh" ;;
esac
echo "frozen checkout of $(git -C "$dir" rev-parse --short=10 HEAD) in $dir"
