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

# For your own data: an overlay with synthetic.enabled false and an input section;
# config/examples/ has one per format (npy, raw, hdf5, netcdf, zarr), see the README.

model:
  preset: jain2017           # the paper's Table 1; shuffle and block8 decode faster

train:
  batch_size: 16
  max_steps: 4000            # about 3.5 minutes on 2 CPU cores with AMX (bf16); see bench/train_budget.py
  max_minutes: 3.5           # the net on CPUs without bf16 (fp32: 500 to 800 steps here, 310 in 4 minutes on
                             # an AVX2-only EPYC): make run within 15 minutes; the report says when it cut training
  max_epochs: 100            # passes over the data: a small dataset stops here, not at the minutes (one
                             # 32^3 volume: 200 steps, where 3.5 minutes ran 2,400 without a gain);
                             # 10 x 4 x 64^3 (make run) needs 25 for the 4,000 steps
  eval_every: 250
  patience: 10               # evaluations without a new minimum of validation MSE
  precision: auto
  device: auto

encode:
  codec: auto                # the better, on a sample, of the autoencoder and SZ3 + learned correction
  latent: quantized          # float32: the paper's store
  target_ratio: null         # null: auto aims at 64:1, the same target on every machine; or target_psnr
  max_psnr_loss: 0.1         # codec autoencoder alone, without a target: its own rate control
  decoder_dtype: float16
  max_abs_error: null        # a number turns on error-bounded mode (see error_bound)
  temporal: {keyframe_every: 8}   # streams coded from the timesteps before where it pays; 1: no time

metrics:
  baselines: [sz3, sperr, zfp]
  wavelets: [db1, db2, db3, dmey, bior2.4]
  level: 3
  paper_wavelet_rows: true   # the wavelets again, bytes counted as the paper counts them

render:
  timesteps: [0, -1]
  variables: [0]              # names or indices (0: the first; C3S in the synthetic set): a user's data has its own names
  image_size: 384
  transfer_function: hydration   # a preset; or a file: config/transfer_function.json is the same as JSON to edit
