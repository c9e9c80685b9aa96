# Convert one SimCol3D sequence into our format; path is the scene folder (SyntheticColon_I, _II or _III) holding
# cam.txt, Frames_<seq>/, SavedPosition_<seq>.txt and SavedRotationQuaternion_<seq>.txt:
# endovo-generate data=simcol3d path=/path/to/SyntheticColon_I data.sequence=S1
kind: simcol3d
path: ${path}               # the scene folder: path=... or data.path=...
sequence: null              # required: the sequence to convert, e.g. S1 for Frames_S1/
camera: null                # a camera.yaml to use instead of cam.txt (see endovo/data/simcol3d.py on cam.txt)
fps: 30.0                   # SimCol3D documents no frame rate: frame i gets the timestamp i / fps
depth_scale: 326400.0       # PNG units per metre in our copy: one unit per SimCol3D depth step (20 cm / 65280)
dataset: simcol3d
split: test
name: ${.sequence}          # the sequence (S1, B3, O2...): one scene folder holds many
