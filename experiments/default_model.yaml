width_factors: [0.35, 0.5, 0.75]
max_train_frames: 4000
