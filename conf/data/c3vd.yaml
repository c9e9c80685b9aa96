# Convert a C3VD registered sequence (<n>_color.png, <nnnn>_depth.tiff, pose.txt) or a C3VDv2 one (rgb/, depth/,
# pose.txt) into our format: endovo-generate data=c3vd path=/path/to/cecum_t1_a data.calibration=cfhq190l
kind: c3vd
path: ${path}               # the source folder: path=... or data.path=...
calibration: null           # the omnidirectional intrinsics: a file in C3VD's config.ini syntax (width, height, cx,
                            # cy, a0-a4, c, d, e), cfhq190l (the CF-HQ190L values published with C3VD), or
                            # null = <path>/config.ini; camera.yaml gets its paraxial pinhole (see endovo/data/c3vd.py)
with_depth: true            # load the depth maps when the folder has them (screening videos have none)
depth_scale: 655350.0       # PNG units per metre in our copy: one unit per C3VD depth step (100 mm / 65535), lossless
dataset: c3vd               # written to <data_root>/<dataset>/<split>/<name>/
split: test
name: null                  # null = the source folder's name
