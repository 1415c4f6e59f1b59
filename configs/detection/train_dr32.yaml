# train_dr.yaml with twice the worlds: 11,200 train images of thirty-two
# train_dr worlds (seeds 0-31, 350 images each) + the same 600 val images
# (worlds 100-101). A smaller step towards train_dr128.yaml, which make models
# uses (docs/experiments.md compares them).
#   vantage data detection --config configs/detection/train_dr32.yaml --out data/detection_dr32 --workers 2
world: train_dr
train_seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15,
              16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31]
images_per_world: 350
