#!/usr/bin/env bash
# Early stopping against the full grid, through a real server and a remote
# worker: PPO TGV, actor_lr × clip (3 × 3 configurations) × 3 seeds,
# EPISODES per job (default 2000), first the whole grid, then the same sweep
# with successive halving at RUNGS (default 500,1000), keeping the best
# ⌈n/ETA⌉ (default 3) by RUNG_SCORE (default curve: the first curve point at
# or past each rung; eval: the first deterministic evaluation of the
# best-agent rule, which needs BEST=eval_peak:EVERY:N with EVERY dividing
# every rung). BEST (default: the server's, curve_peak) is the best-agent
# rule of both runs, so that the two are judged alike. Prints both ranked
# tables, the episodes each spent and whether they keep the same best
# configuration. Usage (from the repository root, after
# `cargo build --profile test -p rlflow-node -p rlflow-worker -p rlflow-cli --bins`,
# which puts the binaries in target/debug):
#
#   nice -n 5 bench/sweep_bench.sh [BIN_DIR] [RUNGS] [SLOTS] [EPISODES] [ETA] [RUNG_SCORE] [BEST]
#
# ACTOR_LRS (default 1e-4,3e-4,1e-3) and CLIPS (default 0.1,0.2,0.3) set the
# grid's axes; CHECKPOINT_EVERY (default 1000) how often jobs checkpoint, so
# that a paused job resumes near its rung (it changes no result: a resumed
# run is bit-identical to an uninterrupted one).
set -euo pipefail
bin=${1:-target/debug}
rungs=${2:-500,1000}
slots=${3:-2}
episodes=${4:-2000}
eta=${5:-3}
rung_score=${6:-curve}
best=${7:-}
dir=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$dir"' EXIT
export RLFLOW_TOKEN=sweep-bench-token-0123456789
"$bin/rlflow-server" --data-dir "$dir/server" --workers 0 --listen 127.0.0.1:0 >"$dir/server.out" 2>"$dir/server.log" &
for _ in $(seq 100); do grep -q http "$dir/server.out" 2>/dev/null && break; sleep 0.1; done
url=$(head -1 "$dir/server.out" | awk '{print $NF}')
"$bin/rlflow-worker" --server "$url" --token "$RLFLOW_TOKEN" --slots "$slots" --data-dir "$dir/worker" 2>"$dir/worker.log" &
cli() { "$bin/rlflow-cli" --server "$url" "$@"; }
sweep=(ppo TGV --seeds 3 --episodes "$episodes" --sweep "actor_lr=${ACTOR_LRS:-1e-4,3e-4,1e-3}"
    --sweep "clip=${CLIPS:-0.1,0.2,0.3}" --eval-episodes 1000 --checkpoint-every "${CHECKPOINT_EVERY:-1000}")
if [ -n "$best" ]; then sweep+=(--best "$best"); fi
run() {
    local id
    id=$(cli submit "${sweep[@]}" "$@" --json | python3 -c 'import json,sys; print(json.load(sys.stdin)["experiment_id"])')
    local start=$SECONDS
    until cli status "$id" --json | python3 -c 'import json,sys; sys.exit(json.load(sys.stdin)["state"] != "done")'; do sleep 2; done
    echo "## sweep $id ($*): $((SECONDS - start)) s wall"
    cli sweep "$id"
    cli sweep "$id" --json >"$dir/sweep-$id.json"
    echo
}
run
run --rungs "$rungs" --eta "$eta" --rung-score "$rung_score"
python3 - "$dir/sweep-1.json" "$dir/sweep-2.json" <<'PY'
import json, sys
full, es = (json.load(open(p)) for p in sys.argv[1:])
def name(c):
    return ", ".join(f"{k}={v}" for k, v in c["overrides"])
def text(c):
    lo, hi = c["iqm_ci95"] if c.get("iqm_ci95") else (float("nan"), float("nan"))
    return f"{name(c)}: IQM {c['iqm']:.3f} [{lo:.3f}, {hi:.3f}]"
fb, eb = full["configs"][0], es["configs"][0]
rank = {name(c): c["rank"] for c in full["configs"]}
print(f"full grid: {full['episodes_spent']} episodes, best {text(fb)}")
print(f"early stopping: {es['episodes_spent']} episodes, best {name(eb)} (rank {rank[name(eb)]} of the full grid)")
print(f"saved: {100 * (1 - es['episodes_spent'] / full['episodes_spent']):.1f}% of the episodes; same best: {name(fb) == name(eb)}")
if name(fb) != name(eb):
    # The early-stopping best's score in the full grid, against the full grid's best.
    same = next(c for c in full["configs"] if name(c) == name(eb))
    overlap = same["iqm_ci95"][1] >= fb["iqm_ci95"][0] and fb["iqm_ci95"][1] >= same["iqm_ci95"][0]
    print(f"in the full grid: {text(same)} vs {text(fb)}; intervals overlap: {overlap}")
PY
