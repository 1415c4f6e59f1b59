# A wider measuring set, never to train on: 1,200 images of twelve more
# train_dr worlds (seeds 102-113, 100 images each). The shipped detector's val
# split holds two worlds (100-101), and one world's few persons move its
# figure: on the sixteen training worlds the shipped detector's person AP@0.5
# within 30 m ranges 0.66-0.85 by world. Twelve worlds measure the same look
# with less of that luck (models/README.md, "How well it fits its own training
# worlds, and how many val worlds").
#   vantage data detection --config configs/detection/valworlds_dr.yaml --out data/detection_valworlds_dr
#   vantage bench detector --data data/detection_valworlds_dr --json
world: train_dr
train_seeds: []
val_seeds: [102, 103, 104, 105, 106, 107, 108, 109, 110, 111, 112, 113]
val_images_per_world: 100
