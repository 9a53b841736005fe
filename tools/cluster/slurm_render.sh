#!/usr/bin/env bash
# Renders a config's dataset as a Slurm job array, then verifies it: two sbatch submissions.
#
#   tools/cluster/slurm_render.sh CONFIG OUT NUM_SHARDS [sbatch options ...]
#   tools/cluster/slurm_render.sh configs/bench.yaml /shared/data/bench 32 --partition=cpu --cpus-per-task=4
#
# Task i of the array runs `datagen render --shard auto --num-shards NUM_SHARDS` (the shard is
# SLURM_ARRAY_TASK_ID), with as many rendering processes as the task has CPUs. A last job, after every
# task has ended (afterany: also after failures), runs `datagen verify`; its log names the shards to
# re-run (`sbatch --array=3,5 ...` with the same command; complete frames are skipped).
# Run it from a checkout where `make setup` was done, on a file system every node sees.
set -euo pipefail
if [ $# -lt 3 ]; then
    echo "usage: $0 CONFIG OUT NUM_SHARDS [sbatch options ...]" >&2
    exit 2
fi
config=$1 out=$2 shards=$3
shift 3
repo=$(cd "$(dirname "$0")/../.." && pwd)
bin=$repo/.venv/bin
[ -x "$bin/datagen" ] || { echo "error: $bin/datagen not found: run make setup in $repo first" >&2; exit 2; }
mkdir -p "$out/slurm-logs"
array=$(sbatch --parsable --job-name=datagen-render --array="0-$((shards - 1))" \
    --output="$out/slurm-logs/render-%a.log" "$@" \
    --wrap "cd '$repo' && '$bin/datagen' render --config '$config' --out '$out' --shard auto \
--num-shards $shards --workers \${SLURM_CPUS_PER_TASK:-1}")
verify=$(sbatch --parsable --job-name=datagen-verify --dependency="afterany:${array%%;*}" \
    --output="$out/slurm-logs/verify.log" "$@" \
    --wrap "cd '$repo' && '$bin/datagen' verify --config '$config' --out '$out' --num-shards $shards")
echo "render array ${array%%;*} ($shards tasks), verify job ${verify%%;*}: logs in $out/slurm-logs"
