# HDF5, one file per timestep, one dataset per variable under /fields, written from
# NumPy arrays indexed a[x, y, z], so each dataset's shape is (X, Y, Z). (A Fortran code's
# a(x, y, z) appears as (Z, Y, X) through HDF5 and needs the default zyx.)
dataset: combustion
synthetic:
  enabled: false
input:
  glob: data/combustion/plt*.h5
  dataset: fields/{variable}            # dataset path inside each file
  variables: [temperature, YOH]         # take these two, in this order
  rename: {YOH: OH}
  axis_order: xyz                       # the dataset's axes, slowest first
