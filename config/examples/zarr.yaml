# An existing Zarr store (v2 or v3): here one array of shape (T, K, Z, Y, X).
# For a group with one array per variable, drop axis_order and list input.variables.
dataset: ocean
synthetic:
  enabled: false
input:
  files: [data/ocean/fields.zarr]
  axis_order: tvzyx
  rename: {var0: salinity, var1: temperature}
ingest:
  chunks: [1, 0, 0, 0]                  # one (t, k) volume per chunk
  shard_timesteps: 4                    # four timesteps x all variables per shard file
