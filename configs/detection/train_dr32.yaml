# train_dr.yaml with twice the worlds: 11,200 train images of thirty-two
# train_dr worlds (seeds 0-31, 350 images each) + the same 600 val images
# (worlds 100-101). A detector trained on sixteen worlds fits persons on its
# training worlds much better than on worlds it has not seen (mAP@0.5 within
# 30 m, persons: 0.872 on 600 training images against 0.751 on the val split),
# so more worlds for the same number of training steps (10 epochs rather than
# 20). train_dr128.yaml, the shipped detector's, has four times as many.
#   vantage data detection --config configs/detection/train_dr32.yaml --out data/detection_dr32 --workers 2
world: train_dr
train_seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15,
              16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31]
images_per_world: 350
