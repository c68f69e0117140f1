#!/bin/bash

# Parameters
#SBATCH --array=0-1%2
#SBATCH --constraint=a100
#SBATCH --cpus-per-task=1
#SBATCH --dependency=aftercorr:1001
#SBATCH --error=<tmp>/root/gold/logs/%A_%a/%A_%a_0_log.err
#SBATCH --gres=gpu:a100:1
#SBATCH --hold
#SBATCH --job-name=thaw-gold-eval-s0-a100-<token>
#SBATCH --kill-on-invalid-dep=yes
#SBATCH --mem=1024M
#SBATCH --nodes=1
#SBATCH --open-mode=append
#SBATCH --output=<tmp>/root/gold/logs/%A_%a/%A_%a_0_log.out
#SBATCH --partition=gpu_a100
#SBATCH --signal=USR2@30
#SBATCH --time=30
#SBATCH --wckey=submitit

# command
export SUBMITIT_EXECUTOR=slurm
srun --unbuffered --output <tmp>/root/gold/logs/%A_%a/%A_%a_%t_log.out --error <tmp>/root/gold/logs/%A_%a/%A_%a_%t_log.err <python> -u -m submitit.core._submit <tmp>/root/gold/logs/%j
