$schema: "https://json-schema.org/draft/2020-12/schema"
title: cvr configuration
description: >
  One file drives the whole DAG and every `cvr` subcommand. Missing keys take the
  defaults below; unknown keys are refused so that a typo is never silently ignored.
type: object
additionalProperties: false
properties:
  dataset:
    type: string
    # a plain folder name: letters, digits, _ . -, not starting with a dot (no "..", no hidden folder)
    pattern: "^[A-Za-z0-9_-][A-Za-z0-9_.-]*$"
    maxLength: 128
    default: synthetic
    description: name of the dataset; outputs go to {results}/{dataset}/
  results:
    type: string
    minLength: 1
    # braces would read as Snakemake wildcards, a newline would split a shell command
    pattern: "^[^{}\\n\\r\\x00]+$"
    default: results
    description: folder that holds every dataset's outputs
  overwrite:
    type: boolean
    default: false
    description: >
      let a stage run by hand replace an existing output that cvr did not write (the
      command line's --force); cvr's own earlier outputs are always replaced

  seed:
    type: integer
    minimum: 0
    default: 0
    description: seed for training, sampling and validation slices
  input:
    type: object
    additionalProperties: false
    default: {}
    description: >
      the user's own files (synthetic.enabled false). See docs/inputs.md and config/examples/
      (one example per format).
    properties:
      format:
        type: string
        enum: [auto, npy, raw, hdf5, netcdf, zarr]
        default: auto
        description: >
          auto tells the format from the first file's extension (.npy/.npz, .f32/.f64/.raw/
          .bin/.dat, .h5/.hdf5, .nc, .zarr)
      glob:
        type: string
        default: ""
        description: >
          files (or Zarr folders) of the timesteps, sorted naturally (t2 before t10). With
          {variable} in it, each variable has its own files: the glob is taken once per name
          in input.variables and the i-th file of each is timestep i.
      files:
        type: array
        items: {type: string, minLength: 1}
        default: []
        description: the files in timestep order, instead of a glob
      variables:
        type: array
        items: {type: string, minLength: 1}
        default: []
        description: >
          the variables to take, by their name in the files, in this order; empty takes all.
          The variables of an unnamed array (a v axis) are called var0, var1, ...
      rename:
        type: object
        additionalProperties: {type: string, pattern: "^[A-Za-z0-9_.+-]+$"}
        default: {}
        description: "new names for variables: {name in the files: name in cvr}"
      dataset:
        type: string
        minLength: 1
        default: "{variable}"
        description: >
          where a variable lives inside an HDF5, NetCDF, npz or Zarr-group file: {variable}
          stands for its name, {timestep} (optional) for a timestep's label when one file
          holds many timesteps as separate datasets (e.g. "step{timestep}/{variable}").
          Without {variable}, the one named array holds every variable along a v axis.
      axis_order:
        type: string
        pattern: "^(auto|[tvzyx]{3,5})$"
        default: auto
        description: >
          the axes of each array as stored, slowest first (C order), from t (time), v
          (variable), z, y, x; e.g. xyz for an array indexed a[x, y, z]. auto is zyx for 3
          axes; with 4, vzyx when one array holds all variables and tzyx when each variable
          is its own array; tvzyx for 5. cvr stores (time, variable, z, y, x) and slices along z.
      raw:
        type: object
        additionalProperties: false
        default: {}
        description: what a raw binary file does not say about itself
        properties:
          dtype:
            type: string
            enum: [float32, float64, float16, int8, int16, int32, int64, uint8, uint16, uint32, uint64]
            default: float32
          byte_order: {type: string, enum: [little, big], default: little}
          shape:
            type: array
            items: {type: integer, minimum: 1}
            default: []
            description: the array in each file, in the order of input.axis_order
          header_bytes: {type: integer, minimum: 0, default: 0, description: "bytes to skip at the start"}
      nonfinite:
        type: string
        enum: [error, fill]
        default: error
        description: >
          error refuses NaN and Inf, naming the file, variable and counts; fill stores
          input.fill_value in their place and records where they were in a mask array
          (0 finite, 1 NaN, 2 +Inf, 3 -Inf)
      missing_value:
        type: [number, array, "null"]
        items: {type: number}
        default: []
        description: >
          the value (or values) that mark missing data in the files, as a land mask's 1e35 or a
          solver's -9999: a voxel holding exactly one of them (compared in the files' dtype) is
          stored as missing, whatever nonfinite says (fill_value in its place, 1 in the mask, as
          NaN under nonfinite fill) and decoded as NaN, as NetCDF's _FillValue is. Without it,
          ingest warns of a value that looks like one (held by many voxels of a volume, at one
          end of its range and farther from its other values than ten times their span)
      fill_value:
        type: [number, string]
        pattern: "^auto$"
        default: auto
        description: >
          what raw.zarr holds where a voxel is missing (NaN and Inf under nonfinite fill, and
          input.missing_value's voxels): auto, a value from the known voxels around it (their
          means over growing blocks, so within the variable's range and following it), or a
          number, the same everywhere; it is part of the data that is normalised and compressed
          (a number outside a variable's range widens the range that error bounds and PSNR are
          measured against), and decodes as NaN or Inf where those were
      spacing:
        type: array
        items: {type: number, exclusiveMinimum: 0}
        minItems: 3
        maxItems: 3
        default: [1.0, 1.0, 1.0]
        description: voxel spacing (z, y, x)
      metadata:
        type: object
        additionalProperties: false
        default: {}
        description: >
          what the files cannot say about their values (npy, raw), or what overrides what they
          say (NetCDF, HDF5 and Zarr attrs, coordinates and times are kept by themselves); the
          store records it and the xarray engine, cvr info and the exports give it back. See
          docs/inputs.md.
        properties:
          attrs:
            type: object
            default: {}
            description: "global attrs, e.g. {institution: ..., source: ...}"
          variables:
            type: object
            additionalProperties: {type: object}
            default: {}
            description: "each variable's attrs by its name in cvr, e.g. {theta: {units: K, standard_name: air_potential_temperature}}"
          time:
            type: object
            additionalProperties: false
            description: >
              the timesteps' times: one number a timestep, with CF units ("days since
              2000-01-01") and calendar; xarray decodes them to datetime64
            properties:
              values: {type: array, items: {type: number}}
              units: {type: string, minLength: 1}
              calendar: {type: string, minLength: 1}
          origin:
            type: array
            items: {type: number}
            minItems: 3
            maxItems: 3
            description: the (z, y, x) coordinates of the first voxel (0, 0, 0 unless given)
          axis_units:
            type: string
            minLength: 1
            description: the units of the z, y and x coordinates (and of input.spacing), e.g. m or um
  ingest:
    type: object
    additionalProperties: false
    default: {}
    description: layout of raw.zarr
    properties:
      chunks:
        type: array
        items: {type: integer, minimum: 0}
        minItems: 4
        maxItems: 4
        default: [1, 0, 0, 0]
        description: >
          a chunk's extent in (time, z, y, x); 0 is the whole axis. A chunk always holds one
          variable. The default is one (t, k) volume per chunk.
      shard_timesteps:
        type: integer
        minimum: 0
        default: 0
        description: >
          0 writes one file per chunk; n > 0 groups the chunks of n timesteps and every variable
          into one shard file (fewer files on a parallel file system). n must be a multiple of
          the time chunk. One writer writes each shard, so peak memory grows with n.
  synthetic:
    type: object
    additionalProperties: false
    default: {}
    properties:
      enabled: {type: boolean, default: true}
      shape:
        type: array
        items: {type: integer, minimum: 8, maximum: 4096}
        minItems: 3
        maxItems: 3
        default: [64, 64, 64]
        description: (Z, Y, X) voxels
      variables: {type: integer, minimum: 1, maximum: 39, default: 4}
      timesteps: {type: integer, minimum: 1, maximum: 10000, default: 10}
      seed: {type: integer, minimum: 0, default: 7}
      volume_fraction: {type: number, exclusiveMinimum: 0, maximum: 0.6, default: 0.38}
      voxel_size_um:
        type: number
        exclusiveMinimum: 0
        default: 1.5
        description: edge of a voxel in micrometres; particle sizes are given in micrometres
      diameter_um:
        type: array
        items: {type: number, exclusiveMinimum: 0}
        minItems: 3
        maxItems: 3
        default: [0.125, 75.0, 22.0]
        description: particle diameters (min, max, mode) in micrometres, as the paper's Datasets 2 and 3
      noise: {type: number, minimum: 0, maximum: 0.5, default: 0.01}
  blocks:
    type: integer
    minimum: 1
    maximum: 100000
    default: 1
    description: >
      jobs per stage for encode and metrics, each a contiguous block of timesteps (on a
      cluster, one SLURM job each); 1 runs each stage as one job
  model:
    type: object
    additionalProperties: false
    default: {}
    properties:
      preset:
        type: string
        enum: [jain2017, shuffle, block8, shuffle4]
        default: jain2017
        description: >
          jain2017 is the paper's Table 1; shuffle and block8 decode the same latent faster;
          shuffle4 keeps a latent 4 times larger (at 1/4 x 1/4), for ratios below about 30:1
      joint:
        type: boolean
        default: false
        description: >
          code the K variables jointly, as the channels of one slice, with one latent per
          slice for all of them; false codes each variable on its own, as the paper
      latent_channels:
        type: [integer, "null"]
        minimum: 1
        maximum: 256
        default: null
        description: latent channels per slice; null takes the preset's (4)
  train:
    type: object
    additionalProperties: false
    default: {}
    properties:
      batch_size: {type: integer, minimum: 1, maximum: 4096, default: 16}
      max_steps: {type: integer, minimum: 1, default: 10000}
      max_minutes: {type: number, exclusiveMinimum: 0, default: 9.0}
      max_epochs:
        type: [number, "null"]
        exclusiveMinimum: 0
        default: null
        description: >
          a budget in the data's own terms: passes over the dataset's voxels (an epoch is as
          many voxels as T x K x Z x Y x X); whichever of max_steps, max_minutes and
          max_epochs comes first stops training. null: steps and minutes only
      crop:
        type: [integer, "null"]
        minimum: 8
        default: 64
        description: >
          side of the random square crops training samples from the slices (a multiple of
          the model's downsampling, 8), so that a step costs the same whatever the slices'
          size; slices narrower than a crop along an axis are taken whole along it.
          Validation is on whole slices. null trains on whole slices, as the paper
      eval_every: {type: integer, minimum: 1, default: 250}
      patience:
        type: integer
        minimum: 1
        default: 10
        description: evaluations without a lower validation MSE before training stops
      validation_slices: {type: integer, minimum: 1, default: 128}
      checkpoint_every: {type: integer, minimum: 1, default: 200}
      rho: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.95}
      learning_rate: {type: number, exclusiveMinimum: 0, default: 1.0}
      precision:
        type: string
        enum: [auto, fp32, bf16]
        default: auto
        description: >
          autocast precision of training; auto is bf16 where the device has fast bf16
          (CUDA with bf16, or a CPU with AMX) and fp32 elsewhere. Encoding and decoding are fp32.
      device:
        type: string
        pattern: "^(auto|cpu|cuda(:[0-9]+)?)$"
        default: auto
      init_from:
        type: [string, "null"]
        default: null
        description: >
          a trained model.pt of the same preset to start from (fine-tuning on new timesteps);
          null trains from Keras-style random weights
      cache_mb:
        type: integer
        minimum: 1
        default: 2048
        description: memory for the normalised volumes training samples from; larger datasets rotate through it
  encode:
    type: object
    additionalProperties: false
    default: {}
    properties:
      codec:
        type: string
        enum: [auto, autoencoder, corrected-sz3]
        default: auto
        description: >
          auto: on a sample of the dataset, the paper's autoencoder (model.pt) or SZ3 with a
          learned correction, whichever has the higher PSNR at the requested ratio
          (target_ratio, else the autoencoder's own) or the higher ratio at target_psnr; in
          error-bounded mode SZ3 at the bound. The choice and both candidates' figures go in the
          store's attrs and the report. autoencoder: the paper's codec alone (as cvr before
          format 5); corrected-sz3: SZ3 with the correction, see docs/codec.md
      temporal:
        type: object
        additionalProperties: false
        default: {}
        description: >
          corrected-sz3: time (format 9). Each stream (a timestep's slab of one variable) is coded
          both on its own and as its residual against a prediction from the same slab's decoded
          values at the one or two timesteps before, and keeps the better (the fewer bytes within
          the bound, the nearer the data at its bytes); see docs/codec.md
        properties:
          keyframe_every:
            type: integer
            minimum: 1
            default: 8
            description: >
              every this many timesteps (and at the first of each block) a keyframe, coded on its
              own: decoding one timestep decodes at most this many others (its group's, and the next
              group's keyframe that a group may be predicted from). 1: no time
              (every stream coded on its own, as before format 9)
      correction:
        type: object
        additionalProperties: false
        default: {}
        description: the learned correction of SZ3's output (codec auto or corrected-sz3)
        properties:
          enabled: {type: boolean, default: true, description: false keeps SZ3 alone}
          channels: {type: integer, minimum: 1, default: 8, description: width of the network's hidden layers}
          layers: {type: integer, minimum: 1, default: 3, description: "3x3x3 convolutions; the halo a slab needs"}
          steps: {type: integer, minimum: 1, default: 800, description: training steps (the reproducible budget)}
          minutes:
            type: number
            exclusiveMinimum: 0
            default: 2.0
            description: >-
              a safety net on the plan's training time, shared by its tries (on SZ3's streams, then on
              the nearest bases' where they are not SZ3's)
          crop: {type: integer, minimum: 4, default: 32, description: side of the random training crops}
          batch: {type: integer, minimum: 1, default: 8, description: crops a step}
          learning_rate: {type: number, exclusiveMinimum: 0, default: 0.003}
          min_gain_db:
            type: number
            default: 0.02
            description: the sample PSNR the correction must add to be kept (a negative number keeps one that loses)
          smaller:
            type: array
            default: [[4, 2]]
            items:
              type: array
              items: {type: integer, minimum: 1}
              minItems: 2
              maxItems: 2
            description: >
              smaller networks ([channels, layers]) tried after the correction of channels x layers
              is kept, on the same bases, each with its own weights counted; the smallest as good
              on the sample (within smaller_within_db of its PSNR; at a target PSNR, no more bytes)
              is kept instead: it decodes faster. []: channels x layers alone
          smaller_within_db:
            type: number
            minimum: 0
            default: 0.05
            description: the sample PSNR a smaller network may lose against channels x layers and be kept
          min_decode_share:
            type: number
            minimum: 0
            default: 0.2
            description: >
              the least decode speed a store may have, as a share of SZ3's at the same bytes, both
              estimated on the sample on this machine (the bases' streams decoded as the reader does,
              the predictions from time at most, the correction run as the reader runs it): a
              correction that would decode slower is not kept, a smaller one of `smaller` that is
              fast enough instead where one pays; where the bases alone are slower (at a target ratio,
              a sample of 2^18 voxels or more), a stream is SPERR's only where it is a margin of dB
              nearer the data than SZ3's and ZFP's (0.25 to 4 dB, then SPERR left out), the least
              that reaches it, never below the sample PSNR of each base alone at the same bytes. 0:
              the correction wherever it pays, each stream the nearest base
          sample_voxels: {type: integer, minimum: 1, default: 16777216, description: voxels of the sample it trains and is judged on}
          precision: {type: string, enum: [auto, fp32, bf16], default: auto, description: bf16 where the hardware has it fast}
      slab_voxels:
        type: integer
        minimum: 1
        default: 16777216
        description: >
          corrected-sz3: SZ3 codes slabs of z-slices of about this many voxels (64 MiB of float32;
          at least 8 slices, at most the volume), each decoded on its own
      sz3_search:
        type: boolean
        default: true
        description: >
          corrected-sz3 at a ratio: each stream is the one nearest the data within its bytes among
          SZ3's three predictors at 9 bounds, 0.85 to 1.2 times the bisection's (SZ3's size is not monotone in
          its bound), and SZ3's interpolation at level-wise bounds (cubic and linear) at 9 bounds around each
          one's own; false: the bisection's stream alone, as the SZ3 baseline
      bases:
        type: array
        items: {enum: [sz3, sperr, zfp]}
        minItems: 1
        uniqueItems: true
        default: [sz3, sperr, zfp]
        description: >
          corrected-sz3: the base codecs each stream (a timestep's slab of one variable) is coded
          with; the one nearest the data at the stream's bytes is kept (under an error bound, the
          smallest within it), and the store records which (format 8). [sz3]: SZ3 alone, as format 7
      batch_slices: {type: integer, minimum: 1, default: 32}
      latent:
        type: string
        enum: [quantized, float32]
        default: quantized
        description: >
          quantized: each latent channel rounded to a step (a fraction of the channel's
          standard deviation), stored as the smallest integer type that holds it and
          zstd-coded; float32: the paper's raw latents
      step:
        type: [number, "null"]
        exclusiveMinimum: 0
        default: null
        description: >
          quantization step as a fraction of each channel's standard deviation; null lets
          rate control choose it (target_ratio, target_psnr, else max_psnr_loss)
      target_ratio:
        type: [number, "null"]
        exclusiveMinimum: 1
        default: null
        description: >
          compression ratio to reach, raw float32 bytes / (stored latents + decoder weights);
          null with no other target: codec auto and corrected-sz3 aim at 64 (a fixed target,
          the same on every machine), codec autoencoder uses its own rate control (max_psnr_loss)
      target_psnr:
        type: [number, "null"]
        default: null
        description: mean PSNR (dB, MAX = 1) to keep, measured on a sample of slices
      max_psnr_loss:
        type: number
        minimum: 0
        default: 0.1
        description: >
          without step or a target: the largest step whose sample PSNR is at most this
          many dB below the float32 latents'
      sample_slices:
        type: integer
        minimum: 8
        default: 256
        description: slices (spread over timesteps and variables) on which rate control measures PSNR
      zstd_level: {type: integer, minimum: 1, maximum: 22, default: 19}
      verify:
        type: string
        enum: [all, sample, "off"]
        default: all
        description: >
          before the store is complete, decode what was written (every volume, or 16 spread
          over the dataset) through its checksums and check it against the original: finite,
          within the bound in error-bounded mode; its PSNR is recorded in the attrs
      decoder_dtype:
        type: string
        enum: [float32, float16]
        default: float16
        description: >
          how the decoder's weights are stored; float16 halves their bytes (the weights are
          rounded before anything is encoded, so predictions and error bounds use them as
          stored). On the default run's model it changed the mean PSNR by less than 0.001 dB;
          float32 is the paper's count
      max_abs_error:
        type: [number, "null"]
        exclusiveMinimum: 0
        default: null
        description: >
          error-bounded mode: every decoded value is within this of the original. The
          autoencoder's reconstruction predicts, the residual is quantized against the bound
          (SZ-style) and zstd-coded, and values it cannot bound are stored exactly
      error_bound:
        type: string
        enum: [absolute, relative]
        default: absolute
        description: >
          absolute: max_abs_error is in each variable's original units; relative: a fraction
          of each variable's value range (max - min over all timesteps)
  metrics:
    type: object
    additionalProperties: false
    default: {}
    properties:
      wavelets:
        type: array
        items: {type: string}
        minItems: 1
        default: [db1, db2, db3, dmey, bior2.4]
      level:
        type: integer
        minimum: 1
        maximum: 8
        default: 3
        description: levels of the 3D wavelet transform
      baselines:
        type: array
        items: {type: string, enum: [sz3, sperr, zfp]}
        uniqueItems: true
        default: [sz3, sperr, zfp]
        description: error-bounded compressors compared beside the wavelets, each matched to the store's bytes (SPERR as hdf5plugin builds it)
      paper_wavelet_rows:
        type: boolean
        default: true
        description: >
          also score each wavelet as the paper counts its bytes (coefficient values only,
          positions free), in rows labelled so
      candidates:
        type: boolean
        default: true
        description: >
          with encode.codec auto, also encode each candidate codec encode did not keep over the whole
          dataset (same config) and put its rows in the table, at its own bytes
      ssim_window:
        type: integer
        minimum: 3
        maximum: 15
        default: 7
        description: side of the square window of SSIM (per z-slice, then averaged); odd
      curve:
        type: object
        additionalProperties: false
        default: {}
        description: the rate-distortion curve of `cvr metrics --curve`
        properties:
          ratios:
            type: array
            items: {type: number, minimum: 1}
            minItems: 2
            default: [8, 16, 32, 64, 128, 256]
            description: compression ratios (raw float32 bytes / bytes) at which every baseline is scored
          timesteps:
            type: array
            items: {type: integer}
            default: []
            description: timestep indices scored (negative from the end); empty is the first, middle and last
  render:
    type: object
    additionalProperties: false
    default: {}
    properties:
      timesteps:
        type: array
        items: {type: integer}
        minItems: 1
        default: [0, -1]
        description: indices of the timesteps to preview; negative counts from the end
      variables:
        type: array
        items: {type: [string, integer]}
        minItems: 1
        default: [0]
        description: names or indices of the variables to preview
      comparison_timestep:
        type: [integer, "null"]
        default: null
        description: timestep of the original / wavelet / autoencoder comparison; null is the middle one
      image_size: {type: integer, minimum: 16, maximum: 4096, default: 384}
      azimuth: {type: number, default: 35.0}
      elevation: {type: number, minimum: -90, maximum: 90, default: 25.0}
      step: {type: number, exclusiveMinimum: 0, maximum: 4, default: 0.25, description: ray step in voxels (0.5 shows wood-grain rings on sharp surfaces)}
      background: 
        type: array
        items: {type: number, minimum: 0, maximum: 1}
        minItems: 3
        maxItems: 3
        default: [1.0, 1.0, 1.0]
      window:
        type: string
        enum: [fit, range]
        default: fit
        description: >
          the values the transfer function's 0-255 spans: fit, from the 0.5th to the 99.5th
          percentile of the variable's values on 16 z-slices of its first, middle and last
          timesteps (of the values apart from the background where one value fills almost all
          the volume), one window a variable, so that a sparse field's structures are seen
          whatever its outliers; range, its whole range over the dataset (min to max). Each
          image's colour bar says the values in the data's units.
      transfer_function:
        type: string
        default: hydration
        description: >
          a cvr JSON file, a ParaView colour-map export, or a preset's name (hydration, grey,
          cool-warm, viridis, shell)
      image_height:
        type: [integer, "null"]
        minimum: 16
        maximum: 4096
        default: null
        description: image height in pixels; null makes the image square (image_size wide)
      projection:
        type: string
        enum: [orthographic, perspective]
        default: orthographic
      fov: {type: number, minimum: 5, maximum: 120, default: 30.0, description: perspective field of view in degrees}
      zoom: {type: number, exclusiveMinimum: 0, maximum: 100, default: 1.0, description: 1 fits the volume's bounding sphere}
      shading:
        type: boolean
        default: true
        description: Phong shading along the gradient with a headlight; false shows emission and absorption only
      resolution:
        type: integer
        minimum: 1
        maximum: 16
        default: 1
        description: >
          decode at 1/resolution (every resolution-th slice, averaged over resolution x
          resolution blocks) for faster previews of large volumes; 1 decodes every voxel
      progressive_strides:
        type: array
        items: {type: integer, minimum: 1}
        minItems: 1
        default: [8, 4, 2, 1]
        description: the passes of cvr render --progressive, every stride-th z-slice decoded in each
      animation:
        type: object
        additionalProperties: false
        default: {}
        properties:
          timesteps:
            type: [array, "null"]
            items: {type: integer}
            default: null
            description: indices of the animation's frames; null is every timestep
          variables:
            type: [array, "null"]
            items: {type: [string, integer]}
            default: null
            description: one GIF per variable; null takes render.variables
          image_size: {type: integer, minimum: 16, maximum: 2048, default: 256}
          fps: {type: number, exclusiveMinimum: 0, maximum: 60, default: 4}
      filters:
        type: object
        additionalProperties: false
        default: {}
        properties:
          layers: {type: integer, minimum: 1, maximum: 6, default: 3, description: the first N convolution layers of the encoder}
          per_layer: {type: integer, minimum: 1, maximum: 256, default: 64, description: filters shown per layer}
          iterations: {type: integer, minimum: 1, maximum: 10000, default: 200}
          seed: {type: integer, default: 0}
  dask:
    type: object
    additionalProperties: false
    default: {}
    properties:
      scheduler:
        type: string
        pattern: "^(threads|processes|synchronous|(tcp|tls|inproc|ucx|ws|wss)://.+)$"
        default: threads
        description: >
          threads, processes or synchronous within the job, or the address of a running
          distributed scheduler (tcp://host:8786) whose workers share the file system
      workers:
        type: integer
        minimum: 0
        default: 0
        description: Dask workers across timesteps; 0 means one per available core
      connect_timeout_s:
        type: number
        exclusiveMinimum: 0
        maximum: 3600
        default: 20
        description: how long to wait for a distributed scheduler (dask.scheduler tcp://...) to answer
