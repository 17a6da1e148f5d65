# PointNetVLAD's Oxford "benchmark_datasets" submaps: 4,096 points each, normalised to [-1, 1]
# (not metres), ground removed. The lite PointNet++ with the original unit-sphere radii
# (0.2 / 0.4, group-all scale 1), no decimation, jitter scaled to the unit cube. Positions are
# UTM metres, so cells stay metric: 5 m cells over submaps taken every ~10 m along each run
# (a starting point, not tuned on the real data).
# Train:     placecell train --config oxford data.dataroot=benchmark_datasets
# Evaluate:  placecell bench oxford --dataroot benchmark_datasets --checkpoint runs/latest
data:
  dataroot: benchmark_datasets
  protocol: paper
  cell_size: 5.0
model:
  preset: lite
  embedding_dim: 256
  normalize: true
  levels:
    - {centroids: 512, radius: 0.2, neighbours: 32, widths: [32, 32, 64]}
    - {centroids: 128, radius: 0.4, neighbours: 64, widths: [64, 64, 128]}
    - {centroids: null, radius: 1.0, neighbours: null, widths: [128, 256, 512]}
augment:
  decimation: 1
  nominal_points: 4096
  jitter_sigma: 0.001
  jitter_clip: 0.005
train:
  epochs: 40
  batch_size: 32
  lr: 0.001
  warmup: 100
  workers: 1
  threads: 2
  device: cpu
  val_every: 5
run:
  name: oxford
