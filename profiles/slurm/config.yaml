# snakemake --profile profiles/slurm --configfile <your overlay>.yaml
# Needs the cluster extra: pip install -e ".[cluster]" (snakemake-executor-plugin-slurm).
# Fill in the CHANGE_ME values for your site: the account to charge, and a CPU and a GPU
# partition. Each rule is one SLURM job; encode and metrics are one job per block of
# timesteps when the config sets blocks (see the README).
executor: slurm
jobs: 64                    # jobs in the queue at once
latency-wait: 60            # shared file systems can be slow to show a job's outputs
retries: 1                  # a second try gets twice the memory (the rules scale mem_mb by attempt)
rerun-incomplete: true
printshellcmds: true
show-failed-logs: true

default-resources:
  slurm_account: CHANGE_ME_account
  slurm_partition: CHANGE_ME_cpu_partition
  runtime: 60               # minutes
  cpus_per_task: 4
  mem_mb: 8000              # rules with their own request (scaled to a timestep's size) override this

set-threads:
  ingest: 8
  normalise: 8
  train: 8
  encode: 8
  encode_plan: 8
  encode_block: 8
  metrics: 8
  metrics_block: 8
  curve: 8
  render: 4
  animation: 8
  filters: 4

set-resources:
  train:
    slurm_partition: CHANGE_ME_gpu_partition
    gpu: 1
    cpus_per_task: 8
    runtime: 720
  encode:
    slurm_partition: CHANGE_ME_gpu_partition
    gpu: 1
    cpus_per_task: 8
    runtime: 240
  encode_plan:
    slurm_partition: CHANGE_ME_gpu_partition
    gpu: 1
    cpus_per_task: 8
  encode_block:
    slurm_partition: CHANGE_ME_gpu_partition
    gpu: 1
    cpus_per_task: 8
    runtime: 240
  ingest:
    cpus_per_task: 8
    runtime: 240
  metrics_block:
    cpus_per_task: 8
    runtime: 240
  metrics:
    cpus_per_task: 8
    runtime: 240
  animation:
    cpus_per_task: 8
