# Tiny flow model for tests and smoke runs; set model.cvae_checkpoint=RUN (a trained CVAE) on the command line.
model:
  preset: smoke
train:
  steps: 20
  batch_size: 4
  window: 16
  lr: 1.0e-3
  warmup: 5
  log_every: 5
  ckpt_every: 10
  ema: 0.9
