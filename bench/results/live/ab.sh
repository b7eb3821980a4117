#!/bin/sh
# The live view's cost on the tick: the same run without `--live`, with it and no client, and
# with it and a client reading every channel (tests/python/live_client.py, on this machine),
# alternated and reversed each round. Usage: ab.sh BIN_DIR ROUNDS
# Prints one JSON line per run: mode, live, cycle p50/p99 (lockstep), period jitter p99 and
# deadline misses (realtime), wall seconds.
BIN=${1:-target/release}; ROUNDS=${2:-5}
PY=${PYTHON:-target/ci-venv/bin/python}
CLIENT=$(dirname "$0")/../../../tests/python/live_client.py
one() { # mode live (0: without --live, 2: --live and no client, 1: --live and a client)
  extra=""
  if [ "$2" = 2 ]; then extra="--live 127.0.0.1:0"; fi
  if [ "$2" = 1 ]; then
    port=$((20000 + $$ % 10000))
    $PY "$CLIENT" ws://127.0.0.1:$port /tmp/live-ab-client.json & cpid=$!
    extra="--live 127.0.0.1:$port"
  fi
  if [ "$1" = lockstep ]; then args="--n 8 --steps 20000 --warmup-ticks 1000"
  else args="--n 8 --mode realtime --rate-hz 1000 --steps 10000 --warmup-ticks 1000"; fi
  $BIN/supervisor run --json --status-line never $args $extra 2>/dev/null | python3 -c "
import json,sys; r=json.load(sys.stdin); t=r['timing']
print(json.dumps({'mode':'$1','live':$2,'cycle_p50':t['cycle_us']['p50'],'cycle_p99':t['cycle_us']['p99'],
 'jitter_p99':t['period_jitter_us']['p99'] if t['period_jitter_us'] else None,'misses':t['deadline_misses'],'wall_s':t['wall_s'],
 'sent':(r.get('live') or {}).get('sent')}))"
  [ "$2" = 1 ] && wait $cpid
}
for r in $(seq 1 "$ROUNDS"); do
  for mode in lockstep realtime; do
    if [ $((r % 2)) = 1 ]; then one $mode 0; one $mode 2; one $mode 1; else one $mode 1; one $mode 2; one $mode 0; fi
  done
done
