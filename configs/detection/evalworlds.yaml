# A measuring set, never to train on: 600 images of the evaluation worlds that
# Table I runs in (configs/worlds/eval.yaml, seeds 200-204; held-out car styles
# and paints, dirt ground, scattered cars). The val worlds of train.yaml share
# the training worlds' look; these do not.
#   vantage data detection --config configs/detection/evalworlds.yaml --out data/detection_evalworlds
#   vantage bench detector --data data/detection_evalworlds --json
world: eval
train_seeds: []
val_seeds: [200, 201, 202, 203, 204]
val_images_per_world: 120
