# The faster bundled model, voxpose_core/data/models/fast.npz (docs/RESULTS.md):
#   .venv/bin/voxpose train --bag build/dataset/train/*.mcap --config experiments/fast_model.yaml \
#       --out voxpose_core/data/models/fast.npz
# Trained on the split's 104 bags (3 turned copies), with the settings the default had then
# (experiments/default_model.yaml before its 7 copies) and two changes that shorten a frame:
# 5 latent dimensions per MPPCA component instead of 10 (the mixture's projection product and
# the moments halve; the paper gives no q) and 150 basis voxels instead of the paper's ~200 (the
# 3DSC and the features shrink with them). Measured on the 1,523 test frames: 8.48 deg overall
# against that default's 8.23 (today's default: 7.27), heading 7.78 against 8.40, MPJPE 71 against
# 69 mm; voxels -> pose 9.6 ms against that default's 13.1 (bench/bench_estimator.py
# [--model ...], one run after the other). Training: 7 min 05 s wall on 2 cores, 7.0 GB peak.
width_factors: [0.5, 0.7]
pose_variance: 0.98
max_train_frames: 20000
mvrvm_rtol: 1.0e-5
mvrvm_max_candidates: 4000
moments: 1.0
moment_components: 400
n_latent: 5
n_basis: 150
