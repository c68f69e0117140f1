#!/bin/bash

# Parameters
#SBATCH --cpus-per-task=1
#SBATCH --error=<tmp>/root/gold/logs/%j/%j_0_log.err
#SBATCH --hold
#SBATCH --job-name=thaw-gold-cache-<token>
#SBATCH --mem=2048M
#SBATCH --nodes=1
#SBATCH --open-mode=append
#SBATCH --output=<tmp>/root/gold/logs/%j/%j_0_log.out
#SBATCH --partition=debug
#SBATCH --signal=USR2@30
#SBATCH --time=30
#SBATCH --wckey=submitit

# command
export SUBMITIT_EXECUTOR=slurm
srun --unbuffered --output <tmp>/root/gold/logs/%j/%j_%t_log.out --error <tmp>/root/gold/logs/%j/%j_%t_log.err <python> -u -m submitit.core._submit <tmp>/root/gold/logs/%j
