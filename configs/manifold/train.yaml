# The shipped navigation networks' training manifold (`make nav-models`).
# Training worlds 0-3, their first 10 targets each (6 cars, 4 persons), the
# paper's radii (4-60 m) at 6 m altitude, on a coarser grid than the paper's
# 76 x 65: 38 angles (9.5 deg) x 29 radii (2 m), so that the whole set
# (40 targets, 44k viewpoints) builds in about 30 minutes on 2 cores
# (measured: ~24 viewpoints/s with 2 workers).
world: train
seeds: [0, 1, 2, 3]
max_targets_per_world: 10
n_angles: 38
n_radii: 29
min_radius_m: 4.0
max_radius_m: 60.0
altitude_m: 6.0
detector: ssd-vgg
checkpoint: models/ssd_vgg.pt
