# The k-means variant of the default model (the paper's Table 1 comparison, Agarwal & Triggs'
# soft-vote histogram over K = 200 centres instead of the MPPCA posteriors); everything else as
# experiments/accurate_model.yaml (the default until the ninth session).
#   .venv/bin/voxpose train --bag build/dataset/train/*.mcap --config experiments/kmeans_model.yaml --out build/models/kmeans.npz
features: kmeans
width_factors: [0.5, 0.75]
pose_variance: 0.98
max_train_frames: 20000
mvrvm_rtol: 1.0e-5
mvrvm_max_candidates: 4500
