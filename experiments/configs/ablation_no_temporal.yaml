# Table 3 ablation on top of small.yaml: temporal_attention false.
model:
  preset: small
  temporal_attention: false
train:
  steps: 100000
  batch_size: 16
  window: 16
  lr: 2.0e-3
  warmup: 30
  grad_clip: 5.0
  log_every: 20
  ckpt_every: 200
  ema: 0.99
  max_minutes: 5
