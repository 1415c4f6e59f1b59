# train_dr.yaml with more persons, a third of them beside a car, and more clutter
# (an experiment for issue 5's persons: configs/detection/train_people.yaml). A
# detector trained on train_dr worlds misses near persons standing against a car
# and takes signboards for persons; in train_dr few persons stand by a car (35 of
# 1,006 on every third training image overlap one), since persons are placed
# clear of the cars.
name: train_people
extent_m: 100
spawn_radius_m: 45
car_layout: [rows, scattered]
ground:
  base: [grass, dry_grass, dirt, gravel]
  random_patches: 8
  patch_materials: [dirt, dry_grass, gravel, asphalt]
  parking_lot: true
sun:
  azimuth_deg: [0, 360]
  elevation_deg: [20, 65]
  shadow_strength: 0.55
population:
  cars: 6
  persons: 12
  persons_beside_cars: 0.35
  trees: 14
  hedges: 3
  walls: 2
  buildings: 2
  distractors: 18
styles:
  car_styles: [saloon, hatchback, suv]
  car_colors:
    - [0.75, 0.08, 0.08]   # red
    - [0.08, 0.18, 0.55]   # blue
    - [0.88, 0.88, 0.88]   # white
    - [0.08, 0.08, 0.09]   # black
    - [0.55, 0.56, 0.58]   # silver
    - [0.1, 0.35, 0.2]     # green
    - [0.9, 0.8, 0.1]      # yellow
    - [0.45, 0.25, 0.1]    # brown
    - [0.1, 0.7, 0.8]      # cyan
    - [0.85, 0.45, 0.6]    # pink
    - [0.35, 0.05, 0.1]    # maroon
    - [0.5, 0.55, 0.2]     # olive
    - [0.3, 0.2, 0.6]      # indigo
  car_color_jitter: 0.15
  shirt_colors:
    - [0.8, 0.15, 0.15]
    - [0.15, 0.35, 0.75]
    - [0.92, 0.92, 0.9]
    - [0.95, 0.75, 0.1]
    - [0.2, 0.2, 0.22]
  trouser_colors:
    - [0.12, 0.18, 0.38]
    - [0.18, 0.18, 0.2]
    - [0.5, 0.44, 0.33]
  person_height_m: [1.5, 1.95]
  child_height_m: [0.95, 1.35]
  child_fraction: 0.2
  walking_fraction: 0.5
  tree_styles: [deciduous]
  greens:
    - [0.18, 0.38, 0.12]
    - [0.24, 0.44, 0.16]
    - [0.3, 0.45, 0.12]
  wall_colors:
    - [0.62, 0.6, 0.56]
    - [0.55, 0.28, 0.2]
  building_colors:
    - [0.86, 0.8, 0.68]
    - [0.72, 0.74, 0.77]
  distractor_styles: [crate, bin, bench, pole, sign]
occlusion:
  fraction: 0.5
  distance_m: [1.5, 4.0]
  kinds: [tree, hedge, wall]
