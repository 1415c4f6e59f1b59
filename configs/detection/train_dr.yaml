# 5,600 train + 600 val images of the train_dr worlds (appearance randomised, each
# seed drawing its ground and car layout: configs/worlds/train_dr.yaml), sixteen
# training worlds of 350 images rather than eight of 700, so that more draws are
# seen: randomised worlds narrow the gap between the val worlds and the
# evaluation worlds (vantage bench detector --data data/detection_evalworlds).
# train_dr32.yaml and train_dr128.yaml (the shipped detector's) hold more of them.
#   vantage data detection --config configs/detection/train_dr.yaml --out data/detection_dr --workers 2
world: train_dr
train_seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]
images_per_world: 350
