# The demo (`placecell demo`): the simulator's `small` world, the lite model, ten epochs.
# Sizing: the small world has about 1,980 training scans, so 10 epochs are ~19,500 samples. The lite
# model trains at about 90-110 samples/s on 2 quiet cores (bench/bench_train.py), so training takes
# 3-4 minutes there. Validation (embedding every database scan) runs once, at the end. Ten epochs
# reach 94 % (mean over maps) and 92 % (all queries) of the Recall@1 at 18 m that this preset
# reaches at 100 epochs, its plateau (learning study, "Coarse cells with the neck").
data:
  dataroot: worlds/small
  protocol: paper
  split_unit: keyframe
  cell_size: 1.0
model:
  preset: lite
  embedding_dim: 256
  normalize: true
  # each embedding channel standardised before the L2 normalisation and the decoder: with the
  # decoders at lr 3, ahead of the preset without both over all validation queries at 9 and 18 m
  # on 3 of 3 seeds (learning study, "The embedding neck")
  neck: batchnorm
augment:
  decimation: 20
  yaw: false  # no random yaw rotation, as lite.yaml (learning study, `head-noyaw`)
loss:
  # 4 m and 16 m cells beside the 1 m ones, at the lighter weights 0.5 and 0.25: lite.yaml's
  # weight 1 each wins at 60 k samples and more, but at this budget it is behind over the maps on
  # the mean of 3 seeds and ahead over all validation queries at 18 m on one seed of 3 (learning
  # study, "The coarse cells at the demo's budget")
  levels:
    - {cell_size: 4, weight: 0.5}
    - {cell_size: 16, weight: 0.25}
train:
  epochs: 10
  batch_size: 32
  lr: 0.002
  scheduler: cosine
  # the class decoders on their own SGD (momentum 0.9), as face recognition trains its
  # classifier: ahead of the paper's single Adam on 3 of 3 seeds in the learning study; at lr 3
  # with the neck, ahead of lr 1 with it on 3 of 3 seeds (learning study, "The embedding neck")
  head_optimizer: sgd
  head_lr: 3.0
  head_weight_decay: 0.0005
  warmup: 20
  workers: 1
  threads: 2
  device: cpu
  val_every: 10
  log_every: 10
run:
  name: demo
