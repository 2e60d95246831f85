#!/bin/bash
# A cfmmr Monte Carlo campaign as a SLURM job array: array task I runs shard I of N (the runs
# whose index mod N is I), N being the array's size, and writes results/shard-I.json.
#
# Submit from the repository root, with the binary built (cargo build --release):
#   mkdir -p results && sbatch deploy/slurm-campaign.sh [--set KEY=VALUE]...
# Arguments after the script go to `cfmmr campaign` (e.g. --set campaign.runs=100000); CONFIG
# and CFMMR in the environment choose the config and the binary. Change --array to change N:
# `--shard auto` reads SLURM_ARRAY_TASK_ID, SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT, so
# the array must be one range (0-63, 1-64, 0-126:2), not a list.
#
# The merge, once every task has ended (here as a job that waits for the array):
#   sbatch --dependency=afterok:<array job id> --wrap \
#     'target/release/cfmmr campaign --merge results --out campaign-result.json --json > campaign-report.json'
# or by hand: target/release/cfmmr campaign --merge results. It refuses a missing or duplicated
# shard, and shards of another campaign; keep other *.json files out of results/.
#
#SBATCH --job-name=cfmmr-campaign
#SBATCH --array=0-63
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=4
#SBATCH --time=02:00:00
#SBATCH --output=results/slurm-%A_%a.out

set -euo pipefail

CONFIG=${CONFIG:-configs/scout.toml}
CFMMR=${CFMMR:-target/release/cfmmr}

mkdir -p results
# campaign.threads (0: every core) is left to the config: the task's cores are its own.
exec "$CFMMR" campaign "$CONFIG" --shard auto --out "results/shard-$SLURM_ARRAY_TASK_ID.json" "$@"
