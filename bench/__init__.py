"""The harness: thin Hydra entry points, experiment tracking, reports and speed benchmarks."""

import os

# No network at run time: MLflow 3 would otherwise send usage telemetry. Set here, in the package every harness
# module belongs to, so that it holds before any of them imports mlflow, whatever their import order.
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
