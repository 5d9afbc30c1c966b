#!/usr/bin/env bash
# Behaviour check for a refactor: render every approx stage of the bundled scenes and the two bundled edits
# with two revisions of matedit, and compare the outputs EXR by EXR (scripts/compare_outputs.py).
#
#   scripts/check_unchanged.sh [OLD_REV [NEW_REV]]        (defaults: HEAD~1 and the working tree)
#   RES=512 STAGES=full scripts/check_unchanged.sh df9137a  (the benchmarks of record's 512x512 images)
#
# RTOL (default 1e-6) is the tolerance relative to each channel's largest value. The translucent channel of
# `full` on translucent.xml varies by about 5e-6 from run to run of the same code (float atomics in the
# dipole splats' scatter-adds), so RTOL=1e-5 separates that noise from a real change.
# Each revision is checked out into a temporary git worktree and run with this checkout's .venv (so both
# use the same Mitsuba and Dr.Jit). About 3 minutes at the default 96x96 on 2 cores.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
"$root/scripts/setup"
old=${1:-HEAD~1}; new=${2:-}
res=${RES:-96}; caches=${CACHES:-3000}; stages=${STAGES:-gbuffer direct indirect1 indirect full}
work=$(mktemp -d); trap 'git -C "$root" worktree remove --force "$work/old" >/dev/null 2>&1 || true;
  [ -n "$new" ] && git -C "$root" worktree remove --force "$work/new" >/dev/null 2>&1 || true; rm -rf "$work"' EXIT
py="$root/.venv/bin/python"

snapshot() {  # snapshot CODE_DIR OUT_DIR
  local code=$1 out=$2 cli=matedit.cli
  [ -f "$code/matedit/app/cli.py" ] && cli=matedit.app.cli
  mkdir -p "$out"
  for s in cornell bunny translucent; do
    for st in $stages; do
      (cd "$code" && PYTHONPATH="$code" "$py" -m $cli render "scenes/$s.xml" --method approx --stage "$st" \
         --res "${res}x${res}" --caches "$caches" -o "$out/${s}_$st.exr" --overwrite --no-progress >/dev/null)
    done
  done
  if [ -z "${STAGES:-}" ]; then
    (cd "$code" && PYTHONPATH="$code" "$py" -m $cli render scenes/translucent.xml --method approx \
       --stage translucent --res "${res}x${res}" -o "$out/translucent_translucent.exr" --overwrite --no-progress >/dev/null)
    for p in cornell_left_wall_red:direct cornell_back_wall_reflection_red:indirect; do
      (cd "$code" && PYTHONPATH="$code" "$py" -m $cli edit scenes/cornell.xml --paint "scenes/paint/${p%%:*}.json" \
         --mode "${p##*:}" --caches "$caches" -o "$out/edit_${p##*:}" --overwrite >/dev/null 2>&1)
    done
  fi
}

git -C "$root" worktree add -q --detach "$work/old" "$old"
echo "check_unchanged: rendering $old" >&2
snapshot "$work/old" "$work/out_old"
if [ -n "$new" ]; then
  git -C "$root" worktree add -q --detach "$work/new" "$new"; newdir="$work/new"
else
  newdir="$root"; new="the working tree"
fi
echo "check_unchanged: rendering $new" >&2
snapshot "$newdir" "$work/out_new"
"$py" "$root/scripts/compare_outputs.py" --rtol "${RTOL:-1e-6}" "$work/out_old" "$work/out_new"
