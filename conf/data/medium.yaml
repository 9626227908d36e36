# Four times small's training samples (1/5 of the paper's per environment) from eight times its
# worlds (20 samples each), on small's grid and K; the same held-out worlds (the same seeds and
# times: the two datasets' held-out-worlds tests are the same samples).
defaults:
  - small
  - _self_

name: medium
root: data/medium
environments: {SA: 317, SO: 577, LM: 188, LC: 66, TA: 170, TB: 230}
samples_per_world: 20
