# A dataset imported from a robot's bag by riskcvar-import-bag (riskcvar.data.bag_import):
#   riskcvar-import-bag run.bag data/bag && riskcvar-train data=bag [data.root=data/<name>]
# The grid and mapping must be the import's: both default to conf/mapping/default.yaml at
# 160 x 160 cells of 0.25 m (import with --mapping conf/... or change grid here to match).
# Nothing is generated: the samples come from the bag.
defaults:
  - small
  - _self_

root: data/bag
name: bag
generate_if_missing: false
