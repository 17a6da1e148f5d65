# The paper's setting (its best row: embedding 512, decimation 20, L2 normalisation on, batch 64),
# PointNet++ SSG backbone in metres, masked cross-entropy over 1 m cells with the 8 neighbours masked.
# Four changes from the learning study: the class decoders train on their own SGD at lr 3, the
# embedding is standardised (neck), 4 m and 16 m cells train beside the 1 m ones, and the training
# views are not rotated (`paper-exact` keeps the single optimiser, the raw embedding, the 1 m
# cells alone and the yaw rotation).
# The paper reports ~40 s per epoch and ~6 h of training on nuScenes (about 540 epochs) on a GPU;
# it does not state the optimiser, so Adam at 1e-3 with a cosine schedule is our choice.
# Run:  placecell train --config paper data.dataroot=/path/to/nuscenes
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
  neck: batchnorm  # the embedding standardised, as lite.yaml (learning study, "The embedding neck")
augment:
  decimation: 20
  yaw: false  # no random yaw rotation, as lite.yaml (learning study, `head-noyaw`)
loss:
  neighbour_radius: 1
  levels:  # 4 m and 16 m cells beside the 1 m ones at weight 1 each, as lite.yaml (learning study)
    - {cell_size: 4, weight: 1.0}
    - {cell_size: 16, weight: 1.0}
train:
  epochs: 500
  batch_size: 64
  lr: 0.001
  optimizer: adam
  scheduler: cosine
  # the class decoders on their own SGD (momentum 0.9), as face recognition trains its
  # classifier: ahead of the paper's single Adam on 3 of 3 seeds in the learning study (measured
  # with the lite model on CPU); lr 3 with the neck, as lite.yaml
  head_optimizer: sgd
  head_lr: 3.0
  head_weight_decay: 0.0005
  warmup: 500
  workers: 4
  device: auto
  val_every: 10
  log_every: 50
eval:
  radii: [2.0, 5.0, 9.0, 18.0, 25.0]
  ks: [1, 5, 10]
run:
  name: paper
