#!/usr/bin/env bash
#SBATCH --job-name=pose-train
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=1
#SBATCH --gpus-per-node=4
#SBATCH --cpus-per-task=32
# Trains a config's pose network with torchrun on every node of the allocation (one process per GPU):
#
#   sbatch tools/cluster/slurm_train.sh configs/paper.yaml runs/paper [pipeline train options, e.g. --resume]
#
# train.batch_size is the global batch (pipelines/training/distributed.py); rank 0 writes the run folder, which
# must be on a file system every node sees. Resubmitting with --resume continues from the last checkpoint.
set -euo pipefail
config=$1 out=$2
shift 2
repo=${SLURM_SUBMIT_DIR:-$(pwd)}
head=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
gpus=${SLURM_GPUS_PER_NODE:-1}
srun "$repo/.venv/bin/torchrun" --nnodes "$SLURM_JOB_NUM_NODES" --nproc-per-node "${gpus##*:}" \
    --rdzv-backend c10d --rdzv-endpoint "$head:29400" --rdzv-id "$SLURM_JOB_ID" \
    -m pipelines.cli train --config "$config" --out "$out" "$@"
