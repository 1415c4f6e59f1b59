# The plain training worlds' dataset: the default DetectionDatasetConfig with
# eight training worlds instead of four (5,600 train images, 700 a world; val
# worlds 100-101, 600 images). The shipped detector's dataset is
# train_dr128.yaml (`make models`), on appearance-randomised worlds.
#   vantage data detection --config configs/detection/train.yaml --out data/detection --workers 2
#   vantage train detector --data data/detection --out /tmp/ssd_plain.pt --epochs 14
train_seeds: [0, 1, 2, 3, 4, 5, 6, 7]
