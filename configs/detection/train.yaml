# The shipped detector's dataset (models/ssd_vgg.pt, `make models`): the default
# DetectionDatasetConfig with eight training worlds instead of four (5,600 train
# images, 700 a world; val worlds 100-101, 600 images).
#   vantage data detection --config configs/detection/train.yaml --out data/detection --workers 2
#   vantage train detector --data data/detection --out models/ssd_vgg.pt --epochs 14
train_seeds: [0, 1, 2, 3, 4, 5, 6, 7]
