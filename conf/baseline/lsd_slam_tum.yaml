# Import a TUM file exported from a /lsd_slam/pose recording (evo_traj bag rec.bag /lsd_slam/pose --save_as_tum).
# baseline=lsd_slam_tum baseline.path=/path/to/lsd_slam_pose.tum
name: lsd_slam_tum
kind: import
format: lsd_slam_tum
path: ???
options: {}
