# One .npy per timestep, each (K, Z, Y, X) float32 (or (Z, Y, X) for one variable).
# .npz works the same way, its named arrays being the variables.
dataset: my_run
synthetic:
  enabled: false
input:
  glob: data/my_run/step_*.npy          # sorted naturally: step_2 before step_10
  rename: {var0: density, var1: pressure}
  spacing: [1.0, 1.0, 1.0]              # voxel size (z, y, x)
