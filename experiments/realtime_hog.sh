#!/usr/bin/env bash
# Real time that cannot hide a lag (issue 20, "Must show"), on a quiet machine:
#   1. the same `evplanner fly --clock realtime --procs --tracker ev --json` with a busy loop
#      (`python3 -c "while True: pass"`) on one core: the flight must be `behind`, with
#      late_ticks > 0 and its drops by stage (`--strict`: exit code 4);
#   2. without the hog, `evplanner bench realtime --flights N --json`: no flight behind (exit 0).
# Writes docs/bench-realtime-hog-<date>.json and docs/bench-realtime-<date>.json (each with the
# command, its exit code and the machine), never over an existing file. Exits 1 unless both came
# out as expected.
#
#   experiments/realtime_hog.sh                 # the measurement (FLIGHTS=10 per tracker, both trackers)
#   FLIGHTS=2 OUT=/tmp/trial experiments/realtime_hog.sh   # a quick trial run
# Options by environment: FLIGHTS (bench flights per tracker, 10), TRACKER (both|ev|depth, both),
# HOG_CORES (the cores a hog is pinned to, one hog each, comma-separated: 0), HOG_NICE (the hogs'
# niceness, 0; each hog runs in its own session, so its autogroup gets it too, as every service's
# does; below 0 needs root, and -10 is the sim's own), SEED (the hogged flight's seed, 0), OUT (docs),
# DATE (UTC date in the names, today).
set -euo pipefail
cd "$(dirname "$0")/.."
FLIGHTS=${FLIGHTS:-10}
TRACKER=${TRACKER:-both}
HOG_CORES=${HOG_CORES:-${HOG_CORE:-0}}
HOG_NICE=${HOG_NICE:-0}
SEED=${SEED:-0}
OUT=${OUT:-docs}
DATE=${DATE:-$(date -u +%F)}
EVP=(python -m evplanner)
HOG_JSON="$OUT/bench-realtime-hog-$DATE.json"
BENCH_JSON="$OUT/bench-realtime-$DATE.json"
mkdir -p "$OUT"
for f in "$HOG_JSON" "$BENCH_JSON"; do
  if [[ -e "$f" ]]; then echo "realtime_hog: $f exists (never overwritten; set DATE or OUT)" >&2; exit 2; fi
done
TMP=$(mktemp -d)
HOGS=()
stop_hogs() { for p in "${HOGS[@]}"; do kill "$p" 2>/dev/null || true; wait "$p" 2>/dev/null || true; done; HOGS=(); }
cleanup() { stop_hogs; rm -rf "$TMP"; }
trap cleanup EXIT

# Writes $1 (the command's JSON on stdout in $2) with the command, its exit code, the hog and the machine.
wrap() {
  python - "$@" <<'EOF'
import json, os, platform, sys
from evplanner.machine import record
out, stdout, rc, command, hog = sys.argv[1:6]
report = json.loads(open(stdout).read())
machine = {**record(), "python": platform.python_version(), "kernel": platform.release(), "load_avg_at_end": os.getloadavg()}
json.dump({**report, "command": command, "exit_code": int(rc), "hog": hog or None, "machine": machine}, open(out, "x"), indent=1)
EOF
}

# 1. The hogged flight.
# Each hog in its own session (as every service is), with the niceness on its process and its autogroup.
for core in ${HOG_CORES//,/ }; do
  setsid taskset -c "$core" python3 -c "while True: pass" &
  HOGS+=($!)
  until [[ "$(ps -o sid= -p "$!" | tr -d ' ')" == "$!" ]]; do  # its own session, not ours
    kill -0 "$!" 2>/dev/null || { echo "realtime_hog: the hog on core $core died at start" >&2; exit 2; }
    sleep 0.05
  done
  renice -n "$HOG_NICE" -p "$!" >/dev/null
  echo "$HOG_NICE" >"/proc/$!/autogroup"
done
HOG_DESC="one 'python3 -c \"while True: pass\"' per core $HOG_CORES, each in its own session at nice $HOG_NICE (process and autogroup)"
sleep 2
CMD="evplanner fly --clock realtime --procs --tracker ev --seed $SEED --strict --json"
set +e
"${EVP[@]}" fly --clock realtime --procs --tracker ev --seed "$SEED" --strict --json >"$TMP/hog.json" 2>"$TMP/hog.err"
RC_HOG=$?
set -e
stop_hogs
tail -n 5 "$TMP/hog.err" >&2 || true
wrap "$HOG_JSON" "$TMP/hog.json" "$RC_HOG" "$CMD" "$HOG_DESC"

# 2. The benchmark, without the hog (after the machine has settled).
sleep 10
CMD="evplanner bench realtime --flights $FLIGHTS --tracker $TRACKER --json"
set +e
"${EVP[@]}" bench realtime --flights "$FLIGHTS" --tracker "$TRACKER" --json >"$TMP/bench.json" 2>"$TMP/bench.err"
RC_BENCH=$?
set -e
tail -n 5 "$TMP/bench.err" >&2 || true
wrap "$BENCH_JSON" "$TMP/bench.json" "$RC_BENCH" "$CMD" ""

python3 - "$HOG_JSON" "$BENCH_JSON" <<'EOF'
import json, sys
hog, bench = (json.load(open(p)) for p in sys.argv[1:3])
drops = {k: n for k, n in hog.get("dropped", {}).items() if n}
print(f"hogged flight: behind {hog.get('behind')}, late_ticks {hog.get('late_ticks')}, max_late_ms {hog.get('max_late_ms', 0):.1f}, "
      f"late_p99_ms {hog.get('late_p99_ms', 0):.1f}, rtf {hog.get('rtf', 0):.3f}, dropped {drops}, exit {hog['exit_code']} -> {sys.argv[1]}")
n, late = len(bench.get("flights", [])), bench.get("behind_flights", [])
print(f"bench realtime: {n - len(late)} of {n} flights not behind{' (behind: ' + ', '.join(late) + ')' if late else ''}, exit {bench['exit_code']} -> {sys.argv[2]}")
ok = hog.get("behind") is True and hog.get("late_ticks", 0) > 0 and hog["exit_code"] == 4 and n > 0 and not late and bench["exit_code"] == 0
print("as expected" if ok else "NOT as expected")
sys.exit(0 if ok else 1)
EOF
