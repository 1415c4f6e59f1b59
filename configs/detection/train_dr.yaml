# The dataset of the detectors shipped from 17 Dec until 18 Dec 15:40 (since
# then `make models` uses train_dr32.yaml: these sixteen worlds and sixteen more):
# 5,600 train + 600 val images of the train_dr worlds (appearance randomised, each
# seed drawing its ground and car layout: configs/worlds/train_dr.yaml), sixteen
# training worlds of 350 images rather than eight of 700, so that more draws are
# seen. On the evaluation worlds it narrowed the gap to the val worlds
# (models/README.md; vantage bench detector --data data/detection_evalworlds).
#   vantage data detection --config configs/detection/train_dr.yaml --out data/detection_dr --workers 2
world: train_dr
train_seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]
images_per_world: 350
