# The paper's exact recipe, kept as it was before the presets moved on: the paper preset (embedding
# 512, decimation 20, L2 on, batch 64, masked cross-entropy over 1 m cells) with every class decoder
# in the model's own Adam, no coarse levels and no sweeps. `paper` adds the sample-efficiency changes
# of the learning study on top of this; a test checks that the two differ only there.
# The paper reports ~40 s per epoch and ~6 h of training on nuScenes (about 540 epochs) on a GPU;
# it does not state the optimiser, so Adam at 1e-3 with a cosine schedule is our choice.
# Run:  placecell train --config paper-exact data.dataroot=/path/to/nuscenes
data:
  dataroot: worlds/bench
  protocol: paper
  split_unit: keyframe
  cell_size: 1.0
model:
  preset: paper
  embedding_dim: 512
  normalize: true
  head: linear
augment:
  decimation: 20
  yaw: true  # the random yaw rotation the presets had before the learning study
loss:
  neighbour_radius: 1
train:
  epochs: 500
  batch_size: 64
  lr: 0.001
  optimizer: adam
  scheduler: cosine
  warmup: 500
  workers: 4
  device: auto
  val_every: 10
  log_every: 50
eval:
  radii: [2.0, 5.0, 9.0, 18.0, 25.0]
  ks: [1, 5, 10]
run:
  name: paper-exact
