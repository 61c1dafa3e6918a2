#!/usr/bin/env bash
# Fly every shipped experiment again, into $OUT/<name> (default results-refly/), for when a change
# alters every flight (the run variation did). Resumable: run it again and each sweep flies only
# what its folder lacks. Runs in its own session at the lowest CPU priority, so that it yields to
# anything else on the machine. Then compare and move the folders over results/ by hand, and
# regenerate the report (`evplanner report results/ -o docs/results.md --readme README.md --force`).
#   setsid experiments/refly.sh > refly.log 2>&1 &
#   EXPERIMENTS="paper-table energy" experiments/refly.sh
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-results-refly}
WORKERS=${WORKERS:-2}
echo 19 > /proc/self/autogroup 2>/dev/null || echo "refly: could not lower this session's CPU share (not root?)" >&2
for e in ${EXPERIMENTS:-paper-table commit-rule tracking stress ablation latency energy}; do
  echo "refly: $e -> $OUT/$e ($(date -u +%FT%TZ))"
  nice -n 19 python -m evplanner sweep "experiments/$e.toml" -o "$OUT/$e" --workers "$WORKERS"
done
echo "refly: done ($(date -u +%FT%TZ))"
