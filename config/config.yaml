# cvr's default run: a synthetic Ca3SiO5-hydration-like dataset made on the fly.
# Every key is described, with its default, in workflow/schemas/config.schema.yaml.
dataset: synthetic
results: results
seed: 0

synthetic:
  enabled: true
  shape: [64, 64, 64]        # Z, Y, X voxels
  variables: 4               # C3S, CSH, CH, Ca_aq
  timesteps: 10
  seed: 7
  volume_fraction: 0.38
  voxel_size_um: 1.5
  diameter_um: [0.125, 75.0, 22.0]   # min, max, mode (the paper's Datasets 2 and 3)
  noise: 0.01

# For your own data: set synthetic.enabled to false and describe the files here.
input:
  format: npy
  glob: ""
  variables: []
  spacing: [1.0, 1.0, 1.0]

model:
  preset: jain2017

train:
  batch_size: 16
  max_steps: 4000
  max_minutes: 4.0
  eval_every: 100
  patience: 8
  precision: auto
  device: auto

metrics:
  wavelets: [db1, db2, db3, dmey, bior2.4]
  level: 3

render:
  timesteps: [0, -1]
  variables: [C3S]
  image_size: 384
  transfer_function: config/transfer_function.json
