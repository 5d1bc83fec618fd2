# The CPU recipe with the `small` size's latent (L x d = 8 x 16 per frame instead of 4 x 8) on the same smoke network.
# Measured (benchmarks/results/topocap-log.md, "Training at CPU scale"): better than cpu_recipe at 2 CPU-minutes on
# unseen topologies, worse on both splits at 15; kept to reproduce that run, not the recipe.
#   python -m experiments.cpu_recipe --data DIR --generate --config cpu_recipe_wide_latent --minutes 15
model:
  preset: smoke
  num_latents: 8
  latent_dim: 16
  root_head: true
  root_scale: 2.0
  world_inputs: true
  mu_init_std: 0.1
  logvar_init: -6.0
  w_kl: 1.0e-5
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
  max_minutes: 15
  clock: cpu  # the budget is CPU time of the training process (robust to a shared machine)
