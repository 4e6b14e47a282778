# One directory per run, under experiments/<task>/ (never chdir: code writes under
# HydraConfig.get().runtime.output_dir). A multirun (-m) puts each job in
# experiments/<task>/multirun/<date>_<time>/<job number>_<its overrides>/ and ends with
# report.md + report.png there (carbc.reports.sweep.SweepReport).
run:
  dir: ${paths.experiments_dir}/${task_name}/${now:%Y-%m-%d}_${now:%H-%M-%S}
sweep:
  dir: ${paths.experiments_dir}/${task_name}/multirun/${now:%Y-%m-%d}_${now:%H-%M-%S}
  subdir: ${carbc_job_dir:${hydra:job.num},${hydra:job.override_dirname}}
job:
  chdir: false
  config:
    override_dirname:
      exclude_keys: [experiment, task_name, hparams_search, hydra/launcher, paths.root_dir, data.store]
callbacks:
  sweep_report:
    _target_: carbc.reports.sweep.SweepReport
