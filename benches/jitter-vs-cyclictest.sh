#!/usr/bin/env bash
# `cfmmr jitter` against cyclictest (Debian's rt-tests), the protocol of issue 18: both at the
# same rate, priority and duration, started at the same moment, each pinned to its own CPU, the
# CPUs swapped between rounds; per round the p99.9 wake-up latency and the cycles more than one
# period late; then the medians and their ratios (targets: p99.9 within 1.2 x cyclictest's,
# cycles over a period within 1.5 x). Installs rt-tests when it is missing.
# Usage: benches/jitter-vs-cyclictest.sh [rounds=4] [duration_s=10] [priority=80] [rate_hz=1000]
#        [cfmmr binary=target/release/cfmmr]
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-4}
duration=${2:-10}
priority=${3:-80}
rate=${4:-1000}
exe=${5:-}
if ! command -v cyclictest >/dev/null; then
    apt-get update -qq >/dev/null && apt-get install -y -qq rt-tests >/dev/null
fi
if [ -z "$exe" ]; then
    cargo build -q --release
    exe=./target/release/cfmmr
fi
interval_us=$((1000000 / rate))
loops=$((duration * rate))
last_cpu=$(($(nproc) - 1))
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for r in $(seq "$rounds"); do
    # Odd rounds: cfmmr on CPU 0, cyclictest on the last; even rounds swapped.
    if [ $((r % 2)) -eq 1 ]; then a=0 b=$last_cpu; else a=$last_cpu b=0; fi
    "$exe" jitter --rate-hz "$rate" --duration-s "$duration" --priority "$priority" --cpu "$a" \
        --json >"$tmp/cfmmr-$r.json" &
    pid=$!
    cyclictest -m -q -p "$priority" -i "$interval_us" -l "$loops" -h 20000 -a "$b" \
        >"$tmp/cyclictest-$r.txt"
    wait "$pid"
    echo "$r $a $b" >>"$tmp/rounds.txt"
done
python3 - "$tmp" "$duration" "$priority" "$rate" "$interval_us" <<'PY'
import json, statistics, sys
tmp, duration, priority, rate, period_us = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5])

def cyclictest(path):
    hist, overflow, maxlat = [], 0, 0
    for line in open(path):
        if line.startswith("# Histogram Overflows"):
            overflow = int(line.split(":")[1].split()[0])
        elif line.startswith("# Max Latencies"):
            maxlat = int(line.split(":")[1].split()[0])
        elif not line.startswith("#") and line.strip():
            us, n = line.split()[:2]
            hist.append((int(us), int(n)))
    total = sum(n for _, n in hist) + overflow
    acc, p999 = 0, maxlat
    for us, n in hist:
        acc += n
        if acc >= 0.999 * total:
            p999 = us
            break
    late = sum(n for us, n in hist if us > period_us) + overflow
    return p999, late

rows = []
for line in open(f"{tmp}/rounds.txt"):
    r, a, b = line.split()
    ours = json.load(open(f"{tmp}/cfmmr-{r}.json"))
    ct_p999, ct_late = cyclictest(f"{tmp}/cyclictest-{r}.txt")
    rows.append((r, a, ours["p99_9_us"], ours["over_period"], b, ct_p999, ct_late))
print(f"wake-up latency, {rate} Hz, FIFO {priority}, {duration} s a round, side by side, pinned and swapped")
print("| round | cfmmr CPU | cfmmr p99.9 us | cycles > 1 period | cyclictest CPU | cyclictest p99.9 us | cycles > 1 period |")
print("|---|---|---|---|---|---|---|")
for r, a, p, late, b, cp, clate in rows:
    print(f"| {r} | {a} | {p:.0f} | {late} | {b} | {cp} | {clate} |")
m = lambda i: statistics.median(row[i] for row in rows)
ratio = lambda x, y: f"{x / y:.2f}" if y else "-"
print(f"| median | | {m(2):.0f} | {m(3):g} | | {m(5):g} | {m(6):g} |")
print(f"ratio of the medians: p99.9 {ratio(m(2), m(5))} (target <= 1.2), cycles over a period "
      f"{ratio(m(3), m(6))} (target <= 1.5)")
PY
