# Dataset generation: riskcvar-generate data=small|paper|tiny [data.KEY=VALUE ...]
# Everything lives under `data` (riskcvar.conf_schemas.DataNode: riskcvar.data.generate.DataConfig
# and the DataModule's riskcvar.data.loading.LoadingConfig), so training (train.yaml) reuses the
# same files and reads the same mapping / cost settings.
defaults:
  - generate_schema
  - data: small
  - _self_

hydra:
  run:
    dir: outputs/generate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
