# The dataset of the detector shipped 18 Dec 15:40-19:00 (since then `make
# models` uses train_dr128.yaml: 128 worlds of 175 images).
# train_dr.yaml with twice the worlds: 11,200 train images of thirty-two
# train_dr worlds (seeds 0-31, 350 images each) + the same 600 val images
# (worlds 100-101). The detector shipped before it fits persons on its training worlds
# much better than on worlds it has not seen (mAP@0.5 within 30 m, persons:
# 0.872 on 600 training images against 0.751 on the val split, 18 Dec), so
# more worlds for the same number of training steps (10 epochs rather than 20).
#   vantage data detection --config configs/detection/train_dr32.yaml --out data/detection_dr32 --workers 2
world: train_dr
train_seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15,
              16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31]
images_per_world: 350
