# SLURM profile for the single-host test cluster of sweeps/cluster/start_slurm.sh (node-a100,
# node-rtx5090; partitions gpu_a100 / gpu_rtx5090; features a100 / rtx5090; fake GRES gpu:<type>:1).
# Copy it for a real cluster: the slots map the protocol's device slots to where a job must run.
name: slurm
backend: slurm
stages:
  cache: {partition: debug, cpus: 1, mem_gb: 2, time_min: 30}
  train: {partition: debug, cpus: 1, mem_gb: 2, time_min: 30}
  eval: {cpus: 1, mem_gb: 1, time_min: 30}
  aggregate: {partition: debug, cpus: 1, mem_gb: 1, time_min: 5}
slots:
  a100: {partition: gpu_a100, constraint: a100, gres: "gpu:a100:1"}
  rtx5090: {partition: gpu_rtx5090, constraint: rtx5090, gres: "gpu:rtx5090:1"}
