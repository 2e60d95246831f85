#!/usr/bin/env bash
# Each reader's peak RSS and wall time on two lockstep recordings of the scout, a short and a long
# one (default 120 s and 1200 s), side by side with the ratio long/short: flat memory is a ratio
# near 1, time linear in length a ratio near the ratio of the lengths.
# Usage: benches/readers-memory.sh [short_s=120] [long_s=1200] [rounds=3]
set -euo pipefail
cd "$(dirname "$0")/.."
short=${1:-120}
long=${2:-1200}
rounds=${3:-3}
cargo build -q --release
exe=$PWD/target/release/cfmmr
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for s in "$short" "$long"; do
    "$exe" launch configs/scout.toml --mode lockstep --duration-s "$s" --run-id "rss-$s-$$" \
        --record "$tmp/$s.mcap" >/dev/null
done
readers=("check" "jitter" "replay --rate 0" "replay --verify" "replay --resimulate" "report --out $tmp/rep")
echo "readers on lockstep recordings of ${short} s ($(du -m "$tmp/$short.mcap" | cut -f1) MB) and ${long} s ($(du -m "$tmp/$long.mcap" | cut -f1) MB), ${rounds} rounds each, min-max:"
printf '%-22s %-16s %-16s %-14s %-14s %s\n' reader "RSS ${short}s MB" "RSS ${long}s MB" "time ${short}s" "time ${long}s" "ratio RSS / time"
for r in "${readers[@]}"; do
    line=()
    for s in "$short" "$long"; do
        : >"$tmp/m.txt"
        for _ in $(seq "$rounds"); do
            # shellcheck disable=SC2086
            /usr/bin/time -f '%M %e' -a -o "$tmp/m.txt" "$exe" $r "$tmp/$s.mcap" >/dev/null 2>&1 || true
        done
        line+=("$(python3 -c "
import sys
rows=[l.split() for l in open('$tmp/m.txt') if l.strip() and l.split()[0].isdigit()]
m=[int(r[0])/1024 for r in rows]; t=[float(r[1]) for r in rows]
print(f'{min(m):.0f}-{max(m):.0f} {min(t):.2f}-{max(t):.2f} {sum(m)/len(m):.1f} {sum(t)/len(t):.3f}')")")
    done
    python3 - "$r" "${line[0]}" "${line[1]}" <<'PY'
import sys
name, a, b = sys.argv[1].split(' --out')[0], sys.argv[2].split(), sys.argv[3].split()
print(f"{name:<22} {a[0]:<16} {b[0]:<16} {a[1]:<14} {b[1]:<14} {float(b[2])/float(a[2]):.2f} / {float(b[3])/max(float(a[3]),1e-9):.1f}")
PY
done
