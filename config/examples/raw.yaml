# Raw binary, SDRBench style (e.g. Hurricane Isabel: Uf01.bin.f32, Vf01.bin.f32, ...):
# one file per variable per timestep, float32 little endian, 100 x 500 x 500, x fastest.
dataset: hurricane
synthetic:
  enabled: false
input:
  format: raw
  glob: data/hurricane/{variable}f*.bin.f32   # {variable} is each name below
  variables: [U, V, TC]
  raw:
    dtype: float32
    byte_order: little
    shape: [100, 500, 500]              # as stored, slowest axis first
  axis_order: zyx                       # x varies fastest in the file
  spacing: [0.2, 0.1, 0.1]
  missing_value: 1.0e35                 # Isabel's land: stored as missing, decoded as NaN
