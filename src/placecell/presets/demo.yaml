# The demo (`placecell demo`): the simulator's `small` world, the lite model, a few epochs.
# Sizing: the small world has about 1,980 training scans, so 3 epochs are ~5,900 samples. The lite
# model trained at 36-90 samples/s on the 2-core machines we measured (bench/bench_train.py): the
# whole demo took 2 min 38 s on the faster one. Validation (embedding every database scan) runs once,
# at the end.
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
# No 4 m and 16 m levels, unlike lite.yaml: at this budget they do not help (learning study, "At
# the demo's budget": 0.532 / 0.585 against 0.540 / 0.585 at 9 / 18 m after 8 k samples, 3 seeds).
train:
  epochs: 3
  batch_size: 32
  lr: 0.002
  scheduler: cosine
  # the class decoders on their own SGD (momentum 0.9), as face recognition trains its
  # classifier: ahead of the paper's single Adam on 3 of 3 seeds in the learning study
  head_optimizer: sgd
  head_lr: 1.0
  head_weight_decay: 0.0005
  warmup: 20
  workers: 1
  threads: 2
  device: cpu
  val_every: 3
  log_every: 10
run:
  name: demo
