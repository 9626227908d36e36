_target_: lightning.pytorch.Trainer
accelerator: cpu
devices: 1
max_epochs: 30
max_steps: -1
precision: 32-true
log_every_n_steps: 10
val_check_interval: 1.0
check_val_every_n_epoch: 1
gradient_clip_val: 1.0
deterministic: ${deterministic}
enable_progress_bar: true
num_sanity_val_steps: 0
plugins:   # checkpoints written to a temporary file, then renamed: never a partial one
  - _target_: riskcvar.training.checkpoint_io.AtomicCheckpointIO
