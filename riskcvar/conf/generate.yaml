# Dataset generation: python -m riskcvar.data.generate data=small|paper|tiny [data.KEY=VALUE ...]
# Everything lives under `data` (riskcvar/conf/data/*.yaml mirror riskcvar.data.generate.DataConfig), so
# training (riskcvar/conf/train.yaml) reuses the same files and reads the same mapping / cost settings.
defaults:
  - data: small
  - _self_

hydra:
  run:
    dir: outputs/generate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
