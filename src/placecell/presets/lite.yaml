# A CPU preset: the lite PointNet++ (half widths, 256-d embedding, L2 on), decimation 20, batch 32,
# two torch threads and one loader worker, the embedding standardised (neck), the decoders on their
# own SGD at lr 3, 4 m and 16 m cells beside the 1 m ones, no yaw rotation. Otherwise as the paper.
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
  # each embedding channel standardised before the L2 normalisation and the decoder; with the
  # decoders at lr 3, ahead of the preset without both at 9 and 18 m over all validation queries
  # on 3 of 3 seeds after 20 k samples (learning study, "The embedding neck")
  neck: batchnorm
augment:
  decimation: 20
  # no random yaw rotation of the training views: without it the lite model found 0.18 / 0.13
  # more of the validation queries at 9 / 18 m after 20 k samples, on every one of 3 seeds
  # (learning study, `head-noyaw`); contrastive training gained more still
  yaw: false
loss:
  # 4 m and 16 m cells beside the 1 m ones, each with its own decoder on the one embedding and
  # as much weight as the 1 m cells: a coarse cell holds scans of several dates, so the encoder
  # is pulled towards what they share (learning study, `coarse`: ahead of contrastive at every
  # budget to 60 k samples at 9 and 18 m on the small world, 3 seeds, and at 21 of 22
  # budget-radius pairs to 300 k samples on the bench world, one seed)
  levels:
    - {cell_size: 4, weight: 1.0}
    - {cell_size: 16, weight: 1.0}
train:
  epochs: 30
  batch_size: 32
  lr: 0.001
  scheduler: cosine
  # the class decoders on their own SGD (momentum 0.9), as face recognition trains its
  # classifier: ahead of the paper's single Adam on 3 of 3 seeds in the learning study; lr 3
  # with the neck (above)
  head_optimizer: sgd
  head_lr: 3.0
  head_weight_decay: 0.0005
  warmup: 100
  workers: 1
  threads: 2
  device: cpu
  val_every: 5
  log_every: 20
run:
  name: lite
