# The bundled default model: `make model` (experiments/split.yaml, 104 training bags).
# Paper defaults for everything else (pipeline.EstimatorConfig): K = 200, R_max = h/3,
# 4 x 5 x 10 bins -- except the pose variance (eq. 1): 90 % keeps M = 13 components, whose
# reconstruction alone costs 5.32 deg mean RMS on the test trials (`python -m experiments.bounds`),
# more than the target; 98 % (M = 29) costs 2.27. Measured: validation 10.88 -> 10.66 deg,
# test 10.07 -> 9.88. Kernel widths below are multiples of the median
# distance between feature vectors; the best is chosen on held-out training trials.
width_factors: [0.5, 0.75]
pose_variance: 0.98
# The regressor on every training frame (12,476) instead of 3,000 evenly spaced: the MVRVM stops
# when no step would gain 1e-5 of the log-likelihood gained so far and considers 4,500 evenly
# spaced frames as basis centres (all frames enter the likelihood). Measured on the frames'
# features (bench/bench_mvrvm.py, the MVRVM's own fixture): held-out test trials 11.34 -> 11.01
# deg pooled RMS, 23 % of the frames kept as relevance vectors (the paper: 24 %), ~2.5 min CPU.
max_train_frames: 20000
mvrvm_rtol: 1.0e-5
mvrvm_max_candidates: 4500
