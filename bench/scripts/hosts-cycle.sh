#!/usr/bin/env bash
# Same rounds: main's binary all local, this branch all local, this branch with agents 4-6 on a
# second host (loopback). Lockstep, n = 6, 5000 ticks; the cycle percentiles of --json.
set -euo pipefail
NEW=${NEW:-target/release/supervisor}; MAIN=${MAIN:-main-supervisor}
ROUNDS=${ROUNDS:-5}; STEPS=${STEPS:-5000}
cyc() { python3 -c "import json,sys; r=json.load(sys.stdin); c=r['timing']['cycle_us']; print(f\"{c['p50']:.1f} {c['p99']:.1f}\")"; }
for r in $(seq 1 "$ROUNDS"); do
  echo "round $r main-local $($MAIN run --n 6 --steps $STEPS --json --live never 2>/dev/null | cyc)"
  echo "round $r new-local $($NEW run --n 6 --steps $STEPS --json --live never 2>/dev/null | cyc)"
  PORT=$((20000 + RANDOM % 20000))
  $NEW join --connect tcp/127.0.0.1:$PORT --host far 2>/dev/null & J=$!
  echo "round $r new-remote $($NEW run --n 6 --steps $STEPS --remote far:4-6 --listen tcp/127.0.0.1:$PORT --json --live never 2>/dev/null | cyc)"
  wait $J
done
