#!/usr/bin/env bash
# A Monte Carlo campaign (or a J/S sweep, or the paper) as a Slurm job array: one shard per
# array task, then the merge as a dependent job.
#   sbatch --array=0-9 deploy/campaigns/mc-slurm.sbatch OUT -- --scenario paper-table2 --runs 300
#   CAMPAIGN=paper sbatch --array=0-3 deploy/campaigns/mc-slurm.sbatch OUT -- --runs 30
#   sbatch --dependency=afterok:<jobid> --wrap 'navbox merge OUT/shard-* --out OUT'
# The shard count is the array's size (SLURM_ARRAY_TASK_COUNT); a failed task is rerun
# alone (sbatch --array=<i> ...) and the merge repeated.
#SBATCH --job-name=navbox-mc
#SBATCH --cpus-per-task=2
#SBATCH --time=02:00:00
#SBATCH --output=navbox-mc-%A_%a.log
set -euo pipefail
out=$1
shift
[ "${1:-}" = "--" ] && shift
i=${SLURM_ARRAY_TASK_ID:?run as a job array}
n=${SLURM_ARRAY_TASK_COUNT:?run as a job array}
# CAMPAIGN: the command, mc (default), js-sweep or paper (its threads option is --jobs).
cmd=${CAMPAIGN:-mc}
case $cmd in
    mc | js-sweep) threads=--threads ;;
    paper) threads=--jobs ;;
    *) echo "CAMPAIGN=$cmd: mc, js-sweep or paper" >&2; exit 2 ;;
esac
exec "${NAVBOX:-navbox}" "$cmd" "$@" "$threads" "${SLURM_CPUS_PER_TASK:-1}" \
    --shard "$i/$n" --out "$out/shard-$i"
