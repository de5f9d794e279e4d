# The bundled default model: `make model` (experiments/split.yaml, 104 training bags).
# Paper defaults for everything else (pipeline.EstimatorConfig): K = 200, R_max = h/3,
# 4 x 5 x 10 bins, 90 % pose variance. Kernel widths below are multiples of the median
# distance between feature vectors; the best is chosen on held-out training trials.
width_factors: [0.5, 0.75]
max_train_frames: 3000
