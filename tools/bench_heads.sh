#!/usr/bin/env bash
# The DiT-B heads (KAM T=1 C=5120, MPM T=16 C=7296; DDIM-10, CFG 1.5, batch 1, random weights, f32),
# Rust (policy/benches/heads.rs) and PyTorch eager (tools/hvla_heads_reference.py bench), one after
# the other in one run on the same number of threads, printed side by side with the ratio.
#   tools/bench_heads.sh            # 1 thread, 5 timed runs each after a warm-up
#   THREADS=2 RUNS=10 tools/bench_heads.sh
# Needs tools/.venv-torch (see tools/README.md). Builds the bench in release (candle included:
# several minutes the first time on 2 cores).
set -euo pipefail
cd "$(dirname "$0")/.."
THREADS=${THREADS:-1}
RUNS=${RUNS:-5}
PY=${PY:-tools/.venv-torch/bin/python}
[[ -x $PY ]] || { echo "bench_heads: $PY missing; make the venv (tools/README.md)" >&2; exit 2; }

export RAYON_NUM_THREADS=$THREADS CANDLE_NUM_THREADS=$THREADS OMP_NUM_THREADS=$THREADS MKL_NUM_THREADS=$THREADS
cargo build --release -p hvla-policy --bench heads -j 2 >&2
BIN=$(cargo bench -p hvla-policy --bench heads --no-run --message-format=json 2>/dev/null \
    | "$PY" -c 'import json,sys; print([m["executable"] for m in map(json.loads, sys.stdin) if m.get("executable") and m["target"]["name"] == "heads"][-1])')
echo "host: $(nproc --all) cpus, load $(cut -d' ' -f1-3 /proc/loadavg), threads $THREADS, $RUNS runs" >&2
RUST=$(HVLA_BENCH_RUNS=$RUNS "$BIN")
TORCH=$("$PY" tools/hvla_heads_reference.py bench --threads "$THREADS" --runs "$RUNS")
"$PY" - "$RUST" "$TORCH" <<'PYEOF'
import json, sys
rust, torch = json.loads(sys.argv[1]), json.loads(sys.argv[2])
print(f"DiT-B, DDIM-{rust['ddim_steps']}, CFG {rust['cfg']}, batch 1, {torch['threads']} thread(s), torch {torch['torch']}, min / median of {rust['runs']} runs (ms per query)")
print(f"{'head':<6}{'rust min':>10}{'rust med':>10}{'torch min':>11}{'torch med':>11}{'ratio (min)':>13}")
tot = [0.0, 0.0, 0.0, 0.0]
for h in ("kam", "mpm"):
    r, t = rust["heads"][h], torch["heads"][h]
    vals = [r["min_ms"], r["median_ms"], t["min_ms"], t["median_ms"]]
    tot = [a + b for a, b in zip(tot, vals)]
    print(f"{h:<6}{vals[0]:>10.1f}{vals[1]:>10.1f}{vals[2]:>11.1f}{vals[3]:>11.1f}{vals[0] / vals[2]:>13.3f}")
print(f"{'sum':<6}{tot[0]:>10.1f}{tot[1]:>10.1f}{tot[2]:>11.1f}{tot[3]:>11.1f}{tot[0] / tot[2]:>13.3f}")
PYEOF
