# Runs and sweeps under logs/; Hydra does not change the working directory.
run:
  dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d_%H-%M-%S}_${run_name}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${now:%Y-%m-%d_%H-%M-%S}
  subdir: ${hydra.job.num}_${run_name}
job:
  chdir: false
job_logging:
  handlers:
    file:
      filename: ${hydra:runtime.output_dir}/${task_name}.log
