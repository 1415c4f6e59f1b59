# The shipped detector's dataset (`make models`): the recipe's 7,000 training
# steps on four times the worlds of train_dr32.yaml at half the images each:
# 22,400 train images of 128 train_dr worlds (seeds 0-99 and 114-141, skipping
# 100-113, which are the val split's and valworlds_dr.yaml's), 175 images each,
# + the same 600 val images (worlds 100-101). More worlds close the persons' gap
# between the training worlds and unseen ones (mAP@0.5 within 30 m; the
# detector's figures are in models/README.md).
#   vantage data detection --config configs/detection/train_dr128.yaml --out data/detection_dr128 --workers 2
world: train_dr
train_seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15,
              16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31,
              32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42, 43, 44, 45, 46, 47,
              48, 49, 50, 51, 52, 53, 54, 55, 56, 57, 58, 59, 60, 61, 62, 63,
              64, 65, 66, 67, 68, 69, 70, 71, 72, 73, 74, 75, 76, 77, 78, 79,
              80, 81, 82, 83, 84, 85, 86, 87, 88, 89, 90, 91, 92, 93, 94, 95,
              96, 97, 98, 99, 114, 115, 116, 117, 118, 119, 120, 121, 122, 123, 124, 125,
              126, 127, 128, 129, 130, 131, 132, 133, 134, 135, 136, 137, 138, 139, 140, 141]
images_per_world: 175
