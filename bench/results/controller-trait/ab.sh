#!/bin/bash
# usage: ab.sh N STEPS WARMUP ROUNDS OUT EXE_A NAME_A EXE_B NAME_B  (order alternates per round)
N=$1; STEPS=$2; WARM=$3; ROUNDS=$4; OUT=$5
: > $OUT
for r in $(seq $ROUNDS); do
  if [ $(( r % 2 )) = 1 ]; then order="A B"; else order="B A"; fi
  for w in $order; do
    if [ $w = A ]; then exe=$6; name=$7; else exe=$8; name=$9; fi
    $exe run --n $N --steps $STEPS --warmup-ticks $WARM --json --live never 2>/dev/null \
      | python3 -c "import json,sys; r=json.load(sys.stdin); c=r['timing']['cycle_us']; print('$name', $r, c['p50'], c['p99'], c['count'])" >> $OUT
  done
done
python3 - "$OUT" <<'PY'
import sys, statistics as st, collections
d = collections.defaultdict(list)
for line in open(sys.argv[1]):
    name, r, p50, p99, n = line.split()
    d[name].append((float(p50), float(p99)))
names = list(d)
for name in names:
    p50 = st.median(x for x, _ in d[name]); p99 = st.median(y for _, y in d[name])
    print(f"{name}: p50 {p50:.2f} us (rounds {min(x for x,_ in d[name]):.2f}-{max(x for x,_ in d[name]):.2f}), p99 {p99:.2f} us")
a, b = names
print(f"p50 {a}/{b} = {st.median(x for x,_ in d[a]) / st.median(x for x,_ in d[b]):.3f}, p99 {a}/{b} = {st.median(y for _,y in d[a]) / st.median(y for _,y in d[b]):.3f}")
PY
