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
    pattern: "^[A-Za-z0-9_.-]+$"
    default: synthetic
    description: name of the dataset; outputs go to {results}/{dataset}/
  results:
    type: string
    minLength: 1
    default: results
    description: folder that holds every dataset's outputs
  seed:
    type: integer
    minimum: 0
    default: 0
    description: seed for training, sampling and validation slices
  input:
    type: object
    additionalProperties: false
    default: {}
    properties:
      format:
        type: string
        enum: [npy]
        default: npy
        description: one .npy file per timestep, each of shape (K, Z, Y, X) or (Z, Y, X)
      glob:
        type: string
        default: ""
        description: >
          files of the timesteps, sorted naturally (t2 before t10); ignored when
          synthetic.enabled is true (the synthetic files are written under the results)
      variables:
        type: array
        items: {type: string, pattern: "^[A-Za-z0-9_.+-]+$"}
        default: []
        description: names of the K variables; empty means var0, var1, ...
      spacing:
        type: array
        items: {type: number, exclusiveMinimum: 0}
        minItems: 3
        maxItems: 3
        default: [1.0, 1.0, 1.0]
        description: voxel spacing (z, y, x)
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
  model:
    type: object
    additionalProperties: false
    default: {}
    properties:
      preset:
        type: string
        enum: [jain2017]
        default: jain2017
  train:
    type: object
    additionalProperties: false
    default: {}
    properties:
      batch_size: {type: integer, minimum: 1, maximum: 4096, default: 16}
      max_steps: {type: integer, minimum: 1, default: 10000}
      max_minutes: {type: number, exclusiveMinimum: 0, default: 9.0}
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
      batch_slices: {type: integer, minimum: 1, default: 32}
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
      transfer_function:
        type: string
        default: config/transfer_function.json
  dask:
    type: object
    additionalProperties: false
    default: {}
    properties:
      scheduler:
        type: string
        enum: [threads, processes, synchronous]
        default: threads
      workers:
        type: integer
        minimum: 0
        default: 0
        description: Dask workers across timesteps; 0 means one per available core
