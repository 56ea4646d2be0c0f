# The paper's Dataset3 in shape: 100^3 voxels x 39 variables x 196 timesteps (57 GB of
# float32), here made synthetically. For planning a cluster run:
#   snakemake -n --profile profiles/slurm --configfile config/dataset3.yaml
# A dry run writes nothing; a real run makes the data on the fly, one timestep at a time.
dataset: dataset3
synthetic:
  enabled: true
  shape: [100, 100, 100]
  variables: 39
  timesteps: 196
blocks: 14                  # 14 timesteps a job for encode and metrics
train:
  device: auto              # CUDA on the GPU partition
  max_steps: 60000
  max_minutes: 600.0
render:
  variables: [0, 1, 2]
  timesteps: [0, 97, -1]
