#!/usr/bin/env bash
# Early stopping against the full grid, through a real server and a remote
# worker: PPO TGV, actor_lr × clip (3 × 3 configurations) × 3 seeds,
# EPISODES per job (default 2000), first the whole grid, then the same sweep
# with successive halving at RUNGS (default 500,1000; eta 3). Prints both ranked
# tables and the episodes each spent. Usage (from the repository root, after
# `cargo build --profile test -p rlflow-node -p rlflow-worker -p rlflow-cli --bins`,
# which puts the binaries in target/debug):
#
#   nice -n 5 bench/sweep_bench.sh [BIN_DIR] [RUNGS] [SLOTS] [EPISODES]
set -euo pipefail
bin=${1:-target/debug}
rungs=${2:-500,1000}
slots=${3:-2}
episodes=${4:-2000}
dir=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$dir"' EXIT
export RLFLOW_TOKEN=sweep-bench-token-0123456789
"$bin/rlflow-server" --data-dir "$dir/server" --workers 0 --listen 127.0.0.1:0 >"$dir/server.out" 2>"$dir/server.log" &
for _ in $(seq 100); do grep -q http "$dir/server.out" 2>/dev/null && break; sleep 0.1; done
url=$(head -1 "$dir/server.out" | awk '{print $NF}')
"$bin/rlflow-worker" --server "$url" --token "$RLFLOW_TOKEN" --slots "$slots" --data-dir "$dir/worker" 2>"$dir/worker.log" &
cli() { "$bin/rlflow-cli" --server "$url" "$@"; }
sweep=(ppo TGV --seeds 3 --episodes "$episodes" --sweep actor_lr=1e-4,3e-4,1e-3 --sweep clip=0.1,0.2,0.3 --eval-episodes 1000)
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
run --rungs "$rungs" --eta 3
python3 - "$dir/sweep-1.json" "$dir/sweep-2.json" <<'PY'
import json, sys
full, es = (json.load(open(p)) for p in sys.argv[1:])
def best(r):
    return ", ".join(f"{k}={v}" for k, v in r["configs"][0]["overrides"])
print(f"full grid: {full['episodes_spent']} episodes, best {best(full)}")
print(f"early stopping: {es['episodes_spent']} episodes, best {best(es)}")
print(f"saved: {100 * (1 - es['episodes_spent'] / full['episodes_spent']):.1f}% of the episodes; same best: {best(full) == best(es)}")
PY
