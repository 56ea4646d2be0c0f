# A run at scale on one machine: 256^3 voxels x 4 variables x 16 timesteps (4.3 GB of float32),
# made by the synthetic generator one timestep at a time, encoded and measured in 4 blocks of
# timesteps. An overlay on config/config.yaml; bench/scale.py --big runs it and tables each
# stage's wall time and peak memory:
#   .venv/bin/python bench/scale.py --big
dataset: scale_4gb
blocks: 4
synthetic:
  shape: [256, 256, 256]
  variables: 4
  timesteps: 16
metrics:
  candidates: false              # the autoencoder encode did not keep, encoded whole to be scored: 25 of the gather's
                                 # 30 min on the run before (its row there: 22.27 dB at 115:1; SZ3 28.07 dB at 63:1)
  wavelets: [db1, bior2.4]       # the paper's best and its simplest; dmey's 62-tap filter alone would take an hour here
  paper_wavelet_rows: false
  curve:                         # one timestep at three ratios: the default 3 timesteps x 6 ratios x 4 codecs,
    timesteps: [8]               # each a bisection on 16M-voxel volumes, ran over 35 min and unfinished here
    ratios: [16, 64, 256]
