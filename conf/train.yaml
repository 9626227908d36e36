# Entry point of `riskcvar-train` (and `make train`): data x model x loss x trainer.
# train_schema (riskcvar.conf_schemas.TrainConfig) holds every key and its default -- seed,
# deterministic, ckpt_path, test, threads, module (the optimizer, scheduler, augmentation,
# alphas) -- and types data, model and module: a misspelt key fails at start, naming it.
defaults:
  - train_schema
  - _self_
  - data: small
  - model: pconv_unet_lite_res_components   # the residual head on the handcrafted costmap
  - loss: cvar_mean         # the CVaR loss with the unbiased tail-mean fit (loss=cvar: the paper's)
  - trainer: cpu
  - logger: tensorboard
  - callbacks: default
  - paths: default
  - hydra: default
  - experiment: null

threads: 1   # one torch thread fits faster than two on a 2-core machine (threads=null: torch's)
