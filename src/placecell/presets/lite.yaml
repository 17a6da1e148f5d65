# A CPU preset: the lite PointNet++ (half widths, 256-d embedding, L2 on), decimation 20, batch 32,
# two torch threads and one loader worker. Everything else as the paper.
# Run:  placecell train --config lite data.dataroot=worlds/small
data:
  dataroot: worlds/small
  protocol: paper
  split_unit: keyframe
  cell_size: 1.0
model:
  preset: lite
  embedding_dim: 256
  normalize: true
augment:
  decimation: 20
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
  name: lite
