# Entry point of `riskcvar-train` (and `make train`): data x model x loss x trainer.
# train_schema (riskcvar.conf_schemas.TrainConfig) holds every key and its default -- seed,
# deterministic, ckpt_path, test, threads, module (the optimizer, scheduler, augmentation,
# alphas) -- and types data, model and module: a misspelt key fails at start, naming it.
defaults:
  - train_schema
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
