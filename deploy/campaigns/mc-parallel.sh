#!/usr/bin/env bash
# A Monte Carlo campaign as N shards on local workers with GNU parallel, then the merge.
#   deploy/campaigns/mc-parallel.sh OUT N JOBS -- <navbox mc arguments>
# e.g.
#   deploy/campaigns/mc-parallel.sh navbox-out/t2 3 2 -- --scenario paper-table2 --runs 30
# Each shard runs with one thread (the workers are the parallelism), its log in OUT/logs; a
# failed shard fails the campaign, and rerunning this script reruns only the shards without
# an mc.json.
# NAVBOX: the navbox binary (default: navbox on PATH, else ./target/release/navbox).
set -euo pipefail
out=$1 n=$2 jobs=$3
shift 3
[ "${1:-}" = "--" ] && shift
nb=${NAVBOX:-$(command -v navbox || echo ./target/release/navbox)}
mkdir -p "$out/logs"
seq 0 $((n - 1)) | parallel --halt now,fail=1 -j "$jobs" \
    "[ -f '$out/shard-{}/mc.json' ] || '$nb' mc $* --threads 1 --shard {}/$n --out '$out/shard-{}' > '$out/logs/shard-{}.log' 2>&1"
"$nb" merge "$out"/shard-*/ --out "$out"
