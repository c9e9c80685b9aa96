"""The parts of `make faults` (bench/diagnostics/faults.py): the stages it interrupts and what their outputs
are (stages.py), one trial of a signal at a random moment (trial.py), and the processes a trial may leave
(processes.py)."""
