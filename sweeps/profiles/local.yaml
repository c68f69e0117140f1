# Local profile (default): every stage runs on this machine through submitit's LocalExecutor,
# at most max_parallel at a time (the sweep's own runner queues the rest). Device slots are
# labels here; they only need to be listed so a typo in a spec's protocol is caught.
name: local
backend: local
max_parallel: 2
stages:
  cache: {cpus: 1, time_min: 60}
  train: {cpus: 1, time_min: 60}
  eval: {cpus: 1, time_min: 60}
  aggregate: {cpus: 1, time_min: 5}
slots:
  a100: {}
  rtx5090: {}
  local-a: {}
  local-b: {}
