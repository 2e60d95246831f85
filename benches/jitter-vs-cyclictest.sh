#!/usr/bin/env bash
# Side by side, at the same moment: `cfmmr jitter` and cyclictest (Debian's rt-tests) at the same
# rate, priority and duration. Prints one table (us). Installs rt-tests when it is missing.
# Usage: benches/jitter-vs-cyclictest.sh [duration_s=30] [priority=80] [rate_hz=1000] [--load]
set -euo pipefail
cd "$(dirname "$0")/.."
duration=${1:-30}
priority=${2:-80}
rate=${3:-1000}
load=${4:-}
if ! command -v cyclictest >/dev/null; then
    apt-get update -qq >/dev/null && apt-get install -y -qq rt-tests >/dev/null
fi
cargo build -q --release
interval_us=$((1000000 / rate))
loops=$((duration * rate))
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
load_flag=()
if [ "$load" = "--load" ]; then
    # Both measure under the same load: busy loops on every core, started once for both.
    for _ in $(seq "$(nproc)"); do (while :; do :; done) & done
    trap 'kill $(jobs -p) 2>/dev/null; rm -rf "$tmp"' EXIT
fi
./target/release/cfmmr jitter --rate-hz "$rate" --duration-s "$duration" --priority "$priority" --json >"$tmp/cfmmr.json" &
cfmmr_pid=$!
cyclictest -m -q -p "$priority" -i "$interval_us" -l "$loops" -h 20000 >"$tmp/cyclictest.txt"
wait "$cfmmr_pid"
python3 - "$tmp/cfmmr.json" "$tmp/cyclictest.txt" "$duration" "$priority" "$rate" "$load" <<'PY'
import json, sys
ours = json.load(open(sys.argv[1]))
hist, overflow, maxlat = [], 0, None
for line in open(sys.argv[2]):
    if line.startswith("# Histogram Overflows"):
        overflow = int(line.split(":")[1].split()[0])
    elif line.startswith("# Max Latencies"):
        maxlat = int(line.split(":")[1].split()[0])
    elif not line.startswith("#") and line.strip():
        us, n = line.split()[:2]
        hist.append((int(us), int(n)))
total = sum(n for _, n in hist) + overflow
def q(p):
    want, acc = p * total, 0
    for us, n in hist:
        acc += n
        if acc >= want:
            return us
    return maxlat
ct = {"p50": q(0.5), "p99": q(0.99), "p99.9": q(0.999), "max": maxlat}
mine = {"p50": ours["p50_us"], "p99": ours["p99_us"], "p99.9": ours["p99_9_us"], "max": ours["max_us"]}
print(f"wake-up latency at {sys.argv[5]} Hz, FIFO {sys.argv[4]}, {sys.argv[3]} s{' under load' if sys.argv[6] else ''}, run side by side (us)")
print("| | p50 | p99 | p99.9 | max |")
print("|---|---|---|---|---|")
print("| cfmmr jitter | " + " | ".join(f"{mine[k]:.1f}" for k in ct) + " |")
print("| cyclictest | " + " | ".join(f"{ct[k]}" for k in ct) + " |")
print("| ratio | " + " | ".join(f"{mine[k] / ct[k]:.2f}" if ct[k] else "-" for k in ct) + " |")
if ours["rt"]["warnings"]:
    print("cfmmr warnings:", "; ".join(ours["rt"]["warnings"]))
PY
