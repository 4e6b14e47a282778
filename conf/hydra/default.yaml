# One directory per run, under experiments/<task>/ (never chdir: code writes under
# HydraConfig.get().runtime.output_dir).
run:
  dir: ${paths.experiments_dir}/${task_name}/${now:%Y-%m-%d}_${now:%H-%M-%S}
sweep:
  dir: ${paths.experiments_dir}/${task_name}/multirun/${now:%Y-%m-%d}_${now:%H-%M-%S}
  subdir: ${hydra:job.override_dirname}
job:
  chdir: false
  config:
    override_dirname:
      exclude_keys: [seed]
