#!/bin/bash

# Parameters
#SBATCH --array=0-1%2
#SBATCH --cpus-per-task=1
#SBATCH --dependency=afterok:1000
#SBATCH --error=<tmp>/root/gold/logs/%A_%a/%A_%a_0_log.err
#SBATCH --gpus-per-node=2
#SBATCH --hold
#SBATCH --job-name=thaw-gold-train-<token>
#SBATCH --kill-on-invalid-dep=yes
#SBATCH --mem=2048M
#SBATCH --nodes=1
#SBATCH --ntasks-per-node=2
#SBATCH --open-mode=append
#SBATCH --output=<tmp>/root/gold/logs/%A_%a/%A_%a_0_log.out
#SBATCH --partition=debug
#SBATCH --signal=USR2@30
#SBATCH --time=120
#SBATCH --wckey=submitit

# command
export SUBMITIT_EXECUTOR=slurm
srun --unbuffered --output <tmp>/root/gold/logs/%A_%a/%A_%a_%t_log.out --error <tmp>/root/gold/logs/%A_%a/%A_%a_%t_log.err <python> -u -m submitit.core._submit <tmp>/root/gold/logs/%j
