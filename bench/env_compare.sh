#!/usr/bin/env bash
# Environment speed before and after: builds core_bench, turb_bench and
# rlflow-cli at BASE (a commit) and at the work tree, then runs them
# alternately, ROUNDS times, so that both sets of figures come from one run
# on one machine state. Usage (from the repository root):
#
#   bench/env_compare.sh BASE [ROUNDS]
#
# The base's sources are exported with `git archive` into
# target/compare/src-BASE and built with the same target directory, so only
# the workspace crates are compiled twice. Binaries are copied to
# target/compare/{base,new}/. Every figure is one thread, per core-second of
# that thread's CPU time, except the evaluator's (`rlflow-cli eval surf TGV`,
# 4000 episodes, 2 threads: wall time, and the process's CPU time).
set -euo pipefail
base=${1:?usage: bench/env_compare.sh BASE [ROUNDS]}
rounds=${2:-2}
root=$(git rev-parse --show-toplevel)
out=$root/target/compare
mkdir -p "$out"

# Build the benches and the CLI in $1 (a source tree) and copy them to $2.
build() {
    local src=$1 dest=$2
    mkdir -p "$dest"
    # turb_bench moved from rlflow-core to rlflow-flow when core was split.
    local turb=rlflow-core
    [ -f "$src/flow/benches/turb_bench.rs" ] && turb=rlflow-flow
    (cd "$src" && CARGO_TARGET_DIR=$root/target cargo bench -p rlflow-core --bench core_bench \
        --no-run --message-format=json 2>/dev/null; CARGO_TARGET_DIR=$root/target cargo bench -p $turb \
        --bench turb_bench --no-run --message-format=json 2>/dev/null; CARGO_TARGET_DIR=$root/target cargo build --release \
        -p rlflow-cli --message-format=json 2>/dev/null) |
        python3 -c '
import json, shutil, sys
dest = sys.argv[1]
for line in sys.stdin:
    try:
        m = json.loads(line)
    except ValueError:
        continue
    exe = m.get("executable")
    if m.get("reason") == "compiler-artifact" and exe:
        name = m["target"]["name"]
        shutil.copy(exe, f"{dest}/{name}")
        print(f"built {name} -> {dest}/{name}")
' "$dest"
}

rev=$(git rev-parse --short "$base")
src=$out/src-$rev
if [ ! -d "$src" ]; then
    mkdir -p "$src"
    git archive "$rev" | tar -x -C "$src"
    # Another version makes other package ids, so the base's workspace crates
    # get their own artifacts and fingerprints in the shared target directory
    # (with the same ids, cargo would take one tree's build for the other's).
    sed -i 's/^version = "\(.*\)"$/version = "\1-base"/' "$src/Cargo.toml"
fi
# NO_BUILD=1 reruns the binaries of the last build.
if [ -z "${NO_BUILD:-}" ]; then
    build "$src" "$out/base"
    build "$root" "$out/new"
fi

eval_tgv() {
    local tm=$out/time.txt
    RAYON_NUM_THREADS=2 /usr/bin/time -f "%U %S" -o "$tm" "$1/rlflow-cli" eval surf TGV --episodes 4000 --json |
        python3 -c '
import json, sys
d = json.load(sys.stdin)
cpu = sum(map(float, open(sys.argv[1]).read().split()))
wall, mean = d["wall_s"], d["mean"]
print(f"  eval surf TGV 4000 episodes, 2 threads: {wall:.3f} s wall, {cpu:.2f} s CPU (whole process), mean {mean}")
' "$tm"
}

for r in $(seq "$rounds"); do
    for which in base new; do
        echo "== round $r: $which ($([ $which = base ] && echo "$rev" || echo "work tree"))"
        "$out/$which/core_bench" --bench vecenv substeps
        "$out/$which/turb_bench" --bench synthetic record
        eval_tgv "$out/$which"
    done
done
