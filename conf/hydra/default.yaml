# One directory per run, under experiments/<task>/ (never chdir: code writes under
# HydraConfig.get().runtime.output_dir). A multirun (-m) puts each job in
# experiments/<task>/multirun/<date>_<time>/<job number>_<its overrides>/ and ends with
# report.md + report.png there (carbc.reports.sweep.SweepReport).
run:
  dir: ${paths.experiments_dir}/${task_name}/${now:%Y-%m-%d}_${now:%H-%M-%S}
sweep:
  dir: ${paths.experiments_dir}/${task_name}/multirun/${now:%Y-%m-%d}_${now:%H-%M-%S}
  # <num>_<override_dirname>, its values cleaned ([a,b] -> a+b, a/b -> a_b) and its length capped
  subdir: ${carbc_job_dir:${hydra:job.num},${hydra:job.override_dirname}}
job:
  chdir: false
  config:
    # Job directory names: head=regression seed=1 -> 0_head-regression__seed-1. No comma and
    # no '=' (Hydra's override grammar needs both quoted), so run_dir=<job dir> works as it is.
    override_dirname:
      kv_sep: '-'
      item_sep: __
      # bookkeeping: where and how fast a job runs, not what it trains
      exclude_keys: [experiment, task_name, hparams_search, hydra/launcher, paths.root_dir, data.store, workers,
                     train.threads, train.device, resume]
callbacks:
  sweep_report:
    _target_: carbc.reports.sweep.SweepReport
