# A typical university/lab SLURM site with two GPU partitions: copy it, then fix partitions, features,
# GRES names, account and the setup lines to your site's (`sinfo -o '%P %f %G'` lists them).
# `thaw sweep launch SPEC --profile path/to/this.yaml` checks every job shape with `sbatch --test-only`
# before submitting anything.
name: site-example
backend: slurm
description: "4xA100 training nodes, A100 and RTX 5090 evaluation nodes"
setup:                                  # run by every job before the stage starts
  - module load cuda/12.4
  - source $HOME/thaw/.venv/bin/activate
array_parallelism: 64                   # array tasks of one array running at once
max_jobs: 4000                          # the sweep's jobs in the queue at once (site limit: MaxSubmitJobs)
requeue: 3                              # a preempted or timed-out job is requeued this many times
max_array_size: 1001                    # `scontrol show config | grep MaxArraySize`
stages:
  cache: {partition: a100, gpus: 4, cpus: 32, mem_gb: 256, time_min: 240, account: mylab}
  train: {partition: a100, gpus: 4, cpus: 32, mem_gb: 320, time_min: 2880, account: mylab}
  eval: {cpus: 16, mem_gb: 24, time_min: 180, account: mylab}
  aggregate: {partition: cpu, cpus: 1, mem_gb: 2, time_min: 10, account: mylab}
slots:                                  # the protocol's device slots: where an evaluation must run
  a100: {partition: a100, constraint: a100, gres: "gpu:a100:1"}
  rtx5090: {partition: rtx5090, constraint: rtx5090, gres: "gpu:rtx5090:1"}
eval_plan:                              # what evaluation jobs are sized from (docs/eval-planning.md)
  # PLACEHOLDERS, not measurements of any site: replace each with your own. supply: the policy's
  # observations/s at batch sizes on each slot's GPU (`thaw bench policy CHECKPOINT --device cuda
  # --batch 1 8 32` on that GPU). env_rates: one core's rates for the benchmark's scenes, measured in its
  # own environment (`thaw bench eval-plan` prints them).
  supply: {a100: "1:150,8:900,32:2400", rtx5090: "1:120,8:700,32:1800"}
  env_rates: {libero: "physics=300,render=60,reset=1.5", robocasa-gr1: "physics=200,render=40,reset=3"}
  margin: 1.5                           # time limit = predicted minutes x this
  reserved_cores: 1                     # kept by the policy server
