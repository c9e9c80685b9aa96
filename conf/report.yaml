# endovo-report: rebuild a study's standard report (Markdown, CSV, PNG) from its tracked MLflow evaluation runs.
# endovo-report study=reproduce-cpu
# endovo-report study=my-study tracking.uri=http://127.0.0.1:5000 lengths_mm=[10,50]
defaults:
  - _self_

study: reproduce-cpu     # tag `study` of the evaluation runs (endovo-evaluate writes one run per method)
experiment: ${study}     # the MLflow experiment holding them: one experiment per study
out_dir: results/${study} # relative paths are taken from the project root; replaced atomically on each build
lengths_mm: null         # path lengths shown in tables and figures; null = every length the runs evaluated
reference_length_mm: 50  # the comparison with the trivial baselines uses the evaluated length nearest this
sample_trajectories: 4   # test sequences drawn in trajectories*.png (round-robin over trajectory classes)
log_to_mlflow: true      # also log the report as a `report` run (tag run_type=report) in the experiment
figures:
  dpi: 150

tracking:
  uri: null              # null = MLFLOW_TRACKING_URI, else sqlite:///<project root>/mlflow.db

hydra:
  run:
    dir: ${project_root:}/outputs/report/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
