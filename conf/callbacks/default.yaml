# The best epoch by validation loss (epochNNN.ckpt), and last.ckpt: the weights at the end of
# every epoch, so it is always the run's final state, the one the test scores and deployment,
# export and ckpt_path=last read. (ModelCheckpoint's own save_last writes last.ckpt only in an
# epoch that also saved a top-k checkpoint: after the best epoch it stops following the run.)
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch{epoch:03d}"
  auto_insert_metric_name: false
  monitor: val_loss
  mode: min
  save_top_k: 1
last_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  enable_version_counter: false
progress_bar:
  _target_: lightning.pytorch.callbacks.TQDMProgressBar
  refresh_rate: 5
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
