# The lite CPU preset trained with a triplet loss instead of the paper's masked cross-entropy:
# positives within 10 m on the same map, negatives beyond 25 m or on another map (MinkLoc3D's
# margin 0.2); a batch of 32 is 16 places × 2 scans. Everything else as the lite preset but the
# embedding neck, which was measured with the classification objective only.
# Run:  placecell train --config lite-contrastive data.dataroot=worlds/small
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
  yaw: false  # no random yaw rotation, as lite.yaml (learning study, `head-noyaw`)
contrastive:
  positive_radius: 10.0
  negative_radius: 25.0
  margin: 0.2
  scans_per_place: 2
train:
  objective: contrastive
  epochs: 30
  batch_size: 32
  lr: 0.001
  scheduler: cosine
  # as lite.yaml, so that the two differ only by the objective (a triplet loss has no class
  # decoders for these to train)
  head_optimizer: sgd
  head_lr: 1.0
  head_weight_decay: 0.0005
  warmup: 100
  workers: 1
  threads: 2
  device: cpu
  val_every: 5
  log_every: 20
run:
  name: lite-contrastive
