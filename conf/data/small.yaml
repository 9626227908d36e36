# The default dataset, riskcvar.conf_schemas.DataNode's defaults (riskcvar.data.generate.DataConfig
# with its sim, mapping, cost and labels, and the DataModule's LoadingConfig): 1/20 of the paper's
# samples per environment, 160 x 160 cells of 0.25 m (40 m, the paper's extent), K = 8 label draws,
# a VLP-16 and five depth cameras on a Spot-sized robot; plus two held-out worlds of every family
# (the honest ID test) with K = 32 draws, so that the per-cell oracle there is sharp.
# paper.yaml, tiny.yaml and bag.yaml start from this file; a data file holds only what differs.
# The mapping and the nominal robot's cost: conf/mapping/default.yaml and
# conf/cost/spot.yaml (one grid: the schema makes mapping.grid `grid`).
defaults:
  - /mapping@mapping: default
  - /cost@cost: spot
  - _self_

name: small
heldout_worlds:  # new world seeds, test only
  worlds: 2
  samples_per_world: 6
