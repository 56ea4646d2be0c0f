# NetCDF, one file holding every timestep along a time dimension (CM1, WRF, MPAS-style
# output), variables (time, z, y, x). scale_factor/add_offset are applied; a voxel that holds
# the file's _FillValue or missing_value is stored as missing whatever input.nonfinite says
# (fill_value: auto, the default, a value from the known voxels around it, recorded in a mask)
# and decodes as NaN. NaN or Inf the file does not declare are refused by name
# (input.nonfinite: error, the default; fill keeps them, as the mask's codes).
dataset: supercell
synthetic:
  enabled: false
input:
  files: [data/supercell/cm1out.nc]
  variables: [theta, qv]
  axis_order: tzyx
