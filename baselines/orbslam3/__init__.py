"""Live monocular ORB-SLAM3 (through the pyorbslam3 wheel), one child process per sequence.

settings.py    the ORB-SLAM3 settings YAML from our camera.yaml and the ORB extractor parameters
vocabulary.py  a user's ORBvoc.txt, or a DBoW2 text vocabulary built from training frames, cached
worker.py      the child process: tracks one sequence, writes trajectory.txt and stats.json
protocol.py    file names and exit codes shared by worker and runner
runner.py      launches the worker with a timeout; crashes become per-sequence error results
baseline.py    the configured baseline (conf/baseline/orbslam3.yaml)
"""

from baselines.orbslam3.baseline import ConfigValueError, OrbSlam3Baseline
from baselines.orbslam3.runner import SequenceResult, run_sequence, run_worker
from baselines.orbslam3.settings import ExtractorParams, SettingsError, write_settings
from baselines.orbslam3.vocabulary import (
    VocabularyError,
    VocabularyParams,
    check_vocabulary,
    ensure_vocabulary,
)

__all__ = [
    "ConfigValueError",
    "ExtractorParams",
    "OrbSlam3Baseline",
    "SequenceResult",
    "SettingsError",
    "VocabularyError",
    "VocabularyParams",
    "check_vocabulary",
    "ensure_vocabulary",
    "run_sequence",
    "run_worker",
    "write_settings",
]
