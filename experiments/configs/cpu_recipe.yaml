# The CPU recipe: a smoke-sized CVAE that beats the rest-pose and first-frame baselines in minutes of one CPU
# thread on the generated demo data (benchmarks/results/topocap-log.md, "Training at CPU scale").
#   topocap train cvae --data DIR --config experiments/configs/cpu_recipe.yaml --out runs/cvae
# What makes it learn: an informative z from the first step (mu_init_std, logvar_init; the default init
# leaves the encoder's output constant at CPU budgets), encoder inputs in the world-aligned frame
# (world_inputs) and a root-trajectory head (root_head) for the creatures' travel; augmentation (model.augment):
# playback speed and, above all, changes of the tree (pruned leaves, a grafted limb: 79 / 71 and 82 / 76 mm for
# two seeds, against 85 / 107 and 92 / 116 with the speed change alone).
model:
  preset: smoke
  root_head: true
  root_scale: 2.0
  world_inputs: true
  mu_init_std: 0.1
  logvar_init: -6.0
  w_kl: 1.0e-5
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
