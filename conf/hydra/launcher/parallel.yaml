# Parallel jobs on this machine (the joblib launcher, loky processes): endovo-train -m hydra/launcher=parallel loss.beta=10,100,auto
# Extends the plugin's own `joblib` config (still selectable as hydra/launcher=joblib, n_jobs=-1: every CPU).
# Each job is a full training process with its own torch threads, so keep n_jobs at or below the cores (or GPUs);
# raise it with hydra.launcher.n_jobs=N. With more than one job, log to an MLflow server (make mlflow-server, then
# tracking.uri=http://127.0.0.1:5000), not to one SQLite file.
defaults:
  - joblib
  - _self_

n_jobs: 2          # jobs running at once
prefer: processes  # loky processes; Hydra does not support the threading backend
verbose: 1         # one line per started and finished job
