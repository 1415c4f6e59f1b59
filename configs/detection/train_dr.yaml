# An experiment (17 Dec): configs/detection/train.yaml on the train_dr worlds
# (appearance randomised: configs/worlds/train_dr.yaml), to measure whether it
# narrows the gap between the val worlds and the evaluation worlds.
#   vantage data detection --config configs/detection/train_dr.yaml --out data/detection_dr --workers 2
world: train_dr
train_seeds: [0, 1, 2, 3, 4, 5, 6, 7]
