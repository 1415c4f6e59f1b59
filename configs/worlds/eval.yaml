# Evaluation worlds: never seen in training. Dirt/gravel ground, conifers,
# scattered cars including held-out styles (van, pickup) and paint colours,
# other clothing, a lower sun from the other side.
name: eval
extent_m: 100
spawn_radius_m: 45
car_layout: scattered
ground:
  base: dirt
  random_patches: 6
  patch_materials: [gravel, dry_grass, asphalt]
  parking_lot: false
sun:
  azimuth_deg: [-80, 80]
  elevation_deg: [20, 50]
  shadow_strength: 0.6
population:
  cars: 6
  persons: 8
  trees: 12
  hedges: 4
  walls: 3
  buildings: 3
  distractors: 14
styles:
  car_styles: [van, pickup, suv, saloon]
  car_colors:
    - [0.95, 0.55, 0.05]   # orange
    - [0.35, 0.12, 0.35]   # purple
    - [0.65, 0.6, 0.45]    # beige
    - [0.05, 0.45, 0.55]   # teal
    - [0.3, 0.3, 0.32]     # graphite
  car_color_jitter: 0.06
  shirt_colors:
    - [0.1, 0.55, 0.3]
    - [0.55, 0.1, 0.45]
    - [0.95, 0.45, 0.1]
    - [0.5, 0.5, 0.52]
  trouser_colors:
    - [0.3, 0.22, 0.12]
    - [0.05, 0.05, 0.06]
    - [0.35, 0.4, 0.3]
  person_height_m: [1.55, 1.9]
  child_height_m: [1.0, 1.3]
  child_fraction: 0.25
  walking_fraction: 0.5
  tree_styles: [conifer, deciduous]
  greens:
    - [0.1, 0.28, 0.16]
    - [0.16, 0.32, 0.2]
  wall_colors:
    - [0.7, 0.65, 0.5]
    - [0.4, 0.42, 0.45]
  building_colors:
    - [0.75, 0.55, 0.45]
    - [0.9, 0.88, 0.85]
  distractor_styles: [crate, bin, bench, pole, sign]
occlusion:
  fraction: 0.5
  distance_m: [1.5, 4.0]
  kinds: [tree, hedge, wall]
