# The candidate detector's dataset (models/candidates/ssd_vgg_8worlds.pt):
# the default DetectionDatasetConfig with eight training worlds instead of four
# (5,600 train images, 700 a world; val worlds 100-101, 600 images).
#   vantage data detection --config configs/detection/train8.yaml --out data/detection8 --workers 2
#   vantage train detector --data data/detection8 --out models/candidates/ssd_vgg_8worlds.pt --epochs 14
train_seeds: [0, 1, 2, 3, 4, 5, 6, 7]
