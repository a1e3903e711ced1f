#!/usr/bin/env bash
# One slice of `cargo xtask reproduce` per Slurm array task; see docs/cluster.md.
#
#   sbatch --array=1-8 docs/slurm-reproduce.sh            # 8 slices of the full reproduction
#   sbatch --array=1-8 docs/slurm-reproduce.sh --seeds 20  # extra arguments go to reproduce
#
# then, once every task has finished:
#
#   cargo xtask report --from results/cluster --out results/cluster
#
# Environment: AMCBF_OUT (default results/cluster, on a file system every node sees) and XTASK
# (default `cargo xtask`; a built binary such as target/release/xtask avoids a build per task).
#SBATCH --job-name=amcbf-reproduce
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --time=02:00:00
set -euo pipefail

: "${SLURM_ARRAY_TASK_ID:?run as a Slurm array job: sbatch --array=1-N $0}"
first="${SLURM_ARRAY_TASK_MIN:-1}"
count="${SLURM_ARRAY_TASK_COUNT:?SLURM_ARRAY_TASK_COUNT is not set (Slurm 18 or newer sets it)}"
# Slices are numbered from 1, whatever the array's first index (--array=0-7 works too).
shard="$((SLURM_ARRAY_TASK_ID - first + 1))/${count}"
out="${AMCBF_OUT:-results/cluster}"
read -r -a xtask <<< "${XTASK:-cargo xtask}"

echo "amcbf: task ${SLURM_ARRAY_TASK_ID} runs slice ${shard} into ${out}"
# Every slice writes only its own run folders under $out/runs, so all tasks can share $out; an
# interrupted or requeued task resumes from its runs' checkpoints.
exec "${xtask[@]}" reproduce --shard "${shard}" --jobs "${SLURM_CPUS_PER_TASK:-1}" --out "${out}" "$@"
