# endovo-export: a trained EndoVO turned into its streaming step as ONNX files (endovo/step_file.py) that ONNX
# Runtime runs without PyTorch; with a training run, the files are logged as its artifacts under exports/.
# endovo-export training_run=<MLflow run id>
# endovo-export checkpoint=checkpoints/cpu/real_endovo/<key>/best.pt out=outputs/export/mine
defaults:
  - _self_

training_run: null          # an MLflow training run id (its best checkpoint), or
checkpoint: null            # a checkpoint file (best.pt); exactly one of the two
out: null                   # folder of the files; null = <work_dir>/<training run id or a hash of the checkpoint path>
work_dir: outputs/export    # downloaded checkpoints, default output folders
variants: [fp32, int8]      # endovo-step.onnx (fp32) and endovo-step-int8.onnx (ONNX Runtime's int8 LSTM)
time_symmetric: true        # export the time-symmetric step, as conf/evaluate.yaml's learned methods run
lstm_reset: window          # the runner's default state reset: window (training window - 1 pairs), never, or N pairs

tracking:
  uri: null                 # null = MLFLOW_TRACKING_URI, else sqlite:///<project root>/mlflow.db

hydra:
  run:
    dir: ${project_root:}/outputs/export/hydra/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
