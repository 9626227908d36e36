# Entry point of `riskcvar-eval ckpt_path=<run>/checkpoints/last.ckpt`: test a trained model
# (nothing is fitted) on the ID split, the held-out worlds and, with data.holdout=ENV, the
# held-out environment, beside the handcrafted baseline. The network's model and loss configs
# come from the checkpoint itself; everything else is train.yaml's (data, a calibration=FILE,
# model.atom_snap, ...), overridable as there.
defaults:
  - train
  - _self_

fit: false
task_name: eval
run_name: eval
