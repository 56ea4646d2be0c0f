# NetCDF, one file holding every timestep along a time dimension (CM1, WRF, MPAS-style
# output), variables (time, z, y, x). scale_factor/add_offset are applied; _FillValue
# becomes NaN, which nonfinite: fill stores as missing (fill_value: auto, the default, a value
# from the known voxels around it) and records in a mask.
dataset: supercell
synthetic:
  enabled: false
input:
  files: [data/supercell/cm1out.nc]
  variables: [theta, qv]
  axis_order: tzyx
  nonfinite: fill
