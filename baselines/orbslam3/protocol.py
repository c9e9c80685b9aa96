"""What the worker process and the runner agree on: file names and exit codes.

Kept apart from worker.py so that importing the package never imports the worker module, which runs as
`python -m baselines.orbslam3.worker` (runpy warns when the module is already in sys.modules)."""

TRAJECTORY_FILE = "trajectory.txt"  # TUM, camera-to-world, every posed frame of every map segment
STATS_FILE = "stats.json"  # written last: its presence means the run finished
EXIT_BAD_INPUT = 2  # the sequence could not be read
EXIT_SLAM_ERROR = 3  # ORB-SLAM3 raised a (C++) exception
WORKER_MODULE = "baselines.orbslam3.worker"
PARENT_PID_ENV = "ENDOVO_ORBSLAM3_PARENT"  # the runner's pid: the worker dies with it (no orphaned ORB-SLAM3)
