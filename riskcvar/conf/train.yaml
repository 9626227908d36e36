# Entry point of `python -m riskcvar.train` (and `make train`): data x model x loss x trainer.
defaults:
  - _self_
  - data: small
  - model: pconv_unet_lite   # fast enough for the paper's ratio; pconv_unet: wider (0.56 M)
  - loss: cvar
  - trainer: cpu
  - logger: tensorboard
  - callbacks: default
  - paths: default
  - hydra: default
  - experiment: null

task_name: train
run_name: ${hydra:runtime.choices.model}_${hydra:runtime.choices.loss}_${split_name:${data.holdout}}
seed: 0
deterministic: false   # torch deterministic algorithms (slower); runs are seeded either way
ckpt_path: null        # `last` resumes from <run dir>/checkpoints/last.ckpt (set hydra.run.dir)
test: true             # ID / OOD / baseline test metrics at the end of every run
threads: null          # torch CPU threads (null: torch's default); sweeps set 1 per job

# CostmapModule's arguments besides model and loss
module:
  optimizer:
    _target_: torch.optim.Adam
    lr: 2.0e-3         # the paper's 5e-4 at batch 1 for 16 GPU-hours; we have minutes on a CPU
  scheduler:           # one warm-up and anneal over the run (total_steps: null = the run's)
    _target_: torch.optim.lr_scheduler.OneCycleLR
    max_lr: ${module.optimizer.lr}
    total_steps: null
    pct_start: 0.1
  augment:
    enabled: true
    rotation_deg: 180.0
    translate: 0.1
    scale_min: 0.9
    scale_max: 1.1
    shear_deg: 5.0
    flip: true
  alpha_scale_px: [4.0, 32.0]   # correlation length of the random training alpha images
  monotonic_every: 1   # the monotonicity term's extra forward pass every N steps (1: paper)
  eval_alphas: [0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95]
