# A few CPU-minutes on rendered videos of generated or small curated data (the results script's default).
# Set model.cvae_checkpoint=RUN (a trained CVAE run folder) on the command line.
model:
  preset: small
train:
  steps: 100000
  batch_size: 16
  window: 16
  lr: 1.0e-3
  warmup: 30
  grad_clip: 1.0
  log_every: 20
  ckpt_every: 200
  ema: 0.99
  max_minutes: 5
