# The real-motion recipe: the CPU recipe trained on curated real assets (folded by rig, generated creatures as
# an addition; python -m experiments.cpu_recipe --curated), decoding from the input's first frame: the decoder
# predicts each joint's change since frame 0 (model.reference), so an untrained model holds the first frame on the
# input's root and training adds the motion z carries. A tenth of the windows decode from the rest pose instead
# (reference_dropout), as retargeting onto another rig does.
model:
  preset: smoke
  root_head: true
  root_scale: 2.0
  world_inputs: true
  mu_init_std: 0.1
  logvar_init: -6.0
  w_kl: 1.0e-5
  reference: first_frame
  reference_dropout: 0.1
  augment:
    speed: [0.8, 1.25]  # each window played 0.8-1.25x as fast (mobjaverse.augment)
    prune: 0.5  # half the windows lose 1 to J // 4 leaves
    graft: 0.5  # half the windows get a copy of one limb, turned about +Y
train:
  steps: 100000
  batch_size: 16
  window: 16
  lr: 3.0e-3
  warmup: 100
  grad_clip: 5.0
  log_every: 50
  ckpt_every: 500
  ema: 0.99
  max_minutes: 30
  clock: cpu  # the budget is CPU time of the training process (robust to a shared machine)
