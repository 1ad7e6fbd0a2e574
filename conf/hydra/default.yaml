# Run folders: logs/<task_name>/runs/<time>/ and logs/<task_name>/multiruns/<time>/<job>/
run:
  dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d}_${now:%H-%M-%S}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${now:%Y-%m-%d}_${now:%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
job_logging:
  handlers:
    file:
      filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log  # train.log, eval.log
# the sweep folder at start and end of a multirun, one error line per failed job, exit status 2 if any failed
callbacks:
  sweep_report:
    _target_: agpose.sweep_report.SweepReport
