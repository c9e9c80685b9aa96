"""The procedural endoscopy simulator: organs, cameras' rays, capsule trajectories and rendering.

Pure numpy/OpenCV, deterministic given a seed, no GPU or OpenGL. Hand-written because no library renders
endoscopic video with exact 6-DoF ground truth without a graphics stack (VR-Caps needs Unity).
"""

GENERATOR_VERSION = "1.0.1"  # 1.0.1: motion blur keeps points without a finite projection in place
