"""What a recording costs, per compression: interleaved rounds of `supervisor run --json` (plain,
`--record` with zstd, lz4 and none, plain again as the control), the order rotating each round.
Prints, per n, the median over the rounds of the report's `timing.cycle_us` quantiles, the
process's start-to-exit time and the recording's bytes per tick.

    python3 measure.py MODE ROUNDS STEPS WARMUP N,N...     (MODE: lockstep, or realtime at 1 kHz)

`SUPERVISOR` names the executable (default: target/release/supervisor).
"""
import json, os, statistics, subprocess, sys, tempfile, time
S = os.environ.get("SUPERVISOR", "target/release/supervisor")
SCRATCH = tempfile.mkdtemp(prefix="record-compression-")
mode, rounds, steps, warmup = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
ns = [int(x) for x in sys.argv[5].split(",")]
variants = ["plain", "zstd", "lz4", "none", "plain again"]
out = {}
for n in ns:
    res = {v: [] for v in variants}
    for r in range(rounds):
        order = variants[r % len(variants):] + variants[:r % len(variants)]
        for v in order:
            f = os.path.join(SCRATCH, f"{n}-{v}.mcap")
            args = [S, "run", "--json", "--live", "never", "--n", str(n), "--steps", str(steps),
                    "--warmup-ticks", str(warmup), "--agent-timeout-ms", "60000", "--startup-timeout-ms", "60000"]
            if mode == "realtime":
                args += ["--mode", "realtime", "--rate-hz", "1000"]
            if not v.startswith("plain"):
                args += ["--record", f, "--record-compression", v]
            t0 = time.monotonic()
            p = subprocess.run(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL)
            wall = time.monotonic() - t0
            assert p.returncode == 0, (args, p.returncode)
            rep = json.loads(p.stdout)
            c = rep["timing"]["cycle_us"]
            size = os.path.getsize(f) if not v.startswith("plain") else None
            if size is not None:
                os.remove(f)
            res[v].append((c["p50"], c["p99"], c["p999"], rep["timing"]["deadline_misses"], wall, size))
    med = lambda xs: statistics.median(xs)
    print(f"\n{mode}, n = {n}, {rounds} rounds of {steps} ticks ({warmup} warm-up)")
    print("| n | variant | p50 us | p99 us | p99.9 us | deadline misses | run s | bytes/tick |")
    print("|---|---|---|---|---|---|---|---|")
    for v in variants:
        xs = res[v]
        b = "-" if xs[0][5] is None else f"{med([x[5] for x in xs]) / steps:.0f}"
        print(f"| {n} | {v} | {med([x[0] for x in xs]):.1f} | {med([x[1] for x in xs]):.1f} | {med([x[2] for x in xs]):.1f} | {sum(x[3] for x in xs)} | {med([x[4] for x in xs]):.2f} | {b} |")
    sys.stdout.flush()
os.rmdir(SCRATCH)
