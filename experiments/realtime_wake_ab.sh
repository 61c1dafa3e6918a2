#!/usr/bin/env bash
# The realtime sim's CPU wake-up latency request, off and on, alternating on one machine
# (docs/benchmarks.md, "Real time"): `evplanner bench realtime --flights N --tracker ev --json`
# ROUNDS times with EVP_WAKE_LATENCY_US=off and then with the default (0 us), each run's JSON
# (with its command, exit code and the machine) kept as $OUT/bench-realtime-wake-<off|on>-<stamp>-<round>.json.
# Run on a quiet machine; every run is kept, none is picked.
#   ROUNDS=2 FLIGHTS=10 OUT=docs/realtime-runs experiments/realtime_wake_ab.sh
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS=${ROUNDS:-2}
FLIGHTS=${FLIGHTS:-10}
OUT=${OUT:-docs/realtime-runs}
STAMP=${STAMP:-$(date -u +%Y-%m-%dT%H%M)}
mkdir -p "$OUT"
for r in $(seq 1 "$ROUNDS"); do
  for mode in off on; do
    f="$OUT/bench-realtime-wake-$mode-$STAMP-$r.json"
    if [[ -e "$f" ]]; then echo "realtime_wake_ab: $f exists (never overwritten; set STAMP or OUT)" >&2; exit 2; fi
    if [[ $mode == off ]]; then export EVP_WAKE_LATENCY_US=off; else unset EVP_WAKE_LATENCY_US; fi
    set +e
    python -m evplanner bench realtime --flights "$FLIGHTS" --tracker ev --json > "$f.tmp"
    code=$?
    set -e
    python - "$f" "$code" "$mode" <<'PY'
import json, sys
from evplanner.machine import record
path, code, mode = sys.argv[1], int(sys.argv[2]), sys.argv[3]
out = json.load(open(path + ".tmp"))
out.update(command="evplanner bench realtime --flights N --tracker ev --json", exit_code=code,
           wake_latency=("EVP_WAKE_LATENCY_US=off" if mode == "off" else "default (0 us)"), machine=record())
json.dump(out, open(path, "w"), indent=1)
f = out["flights"]
print(f"{mode}: {sum(not x['behind'] for x in f)}/{len(f)} not behind; steal median {out['cpu_steal_pct']['median']:.1f} % max {out['cpu_steal_pct']['max']:.1f} %; "
      f"max late per flight " + " ".join(f"{x['max_late_ms']:.0f}" for x in f))
PY
    rm -f "$f.tmp"
  done
done
