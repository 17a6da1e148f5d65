# The lite CPU preset with the OverlapTransformer-style range-image encoder instead of PointNet++
# (256-d embedding, L2 on, the paper's masked cross-entropy). The range image is a projection of
# the whole sweep, so no decimation. Everything else as the lite preset, but the class decoders stay
# in the model's Adam and the embedding is not standardised: their own SGD and the neck were
# measured on PointNet++ only.
# Run:  placecell train --config lite-range-image data.dataroot=worlds/small
data:
  dataroot: worlds/small
  protocol: paper
  split_unit: keyframe
  cell_size: 1.0
model:
  preset: lite
  encoder: range_image
  embedding_dim: 256
  normalize: true
augment:
  decimation: 1
  yaw: false  # as lite.yaml (measured on PointNet++ only)
train:
  epochs: 30
  batch_size: 32
  lr: 0.001
  scheduler: cosine
  warmup: 100
  workers: 1
  threads: 2
  device: cpu
  val_every: 5
  log_every: 20
run:
  name: lite-range-image
