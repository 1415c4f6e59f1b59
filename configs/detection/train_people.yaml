# An experiment for issue 5's persons, not the shipped recipe: sixteen worlds of
# 350 images (as train_dr.yaml) of the train_people worlds, which have 12
# persons rather than 8, a third of them beside a car, and 18 clutter objects
# rather than 12 (configs/worlds/train_people.yaml).
#   vantage data detection --config configs/detection/train_people.yaml --out data/detection_people --workers 2
world: train_people
train_seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]
images_per_world: 350
