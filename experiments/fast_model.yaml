# The faster bundled model, voxpose_core/data/models/fast.npz (docs/RESULTS.md):
#   .venv/bin/voxpose train --bag build/dataset/train/*.mcap --config experiments/fast_model.yaml \
#       --out voxpose_core/data/models/fast.npz
# Trained on the split's 104 bags (3 turned copies), with the settings the default had in the
# fifth session (experiments/default_model.yaml before its 7 copies) and two changes that shorten
# a frame: 5 latent dimensions per MPPCA component instead of 10 (the mixture's projection
# product and the moments halve; the paper gives no q) and 150 basis voxels instead of the
# paper's ~200 (the 3DSC and the features shrink with them); since the eighth session also the
# default's occupancy histogram (weight 2, PCA 128). Measured on the 1,523 test frames: 7.52 deg
# overall (without the histogram 8.48; the default 7.27), heading 4.96 (7.78; 4.67), MPJPE 68 mm
# (71; 63); voxels -> pose 7.55 ms against 7.01 without the histogram and ~12.2 for the default
# on a quiet morning (passes alternated). Training: 9 min 06 s wall on 2 cores, 6.5 GB peak.
width_factors: [0.5, 0.7]
pose_variance: 0.98
max_train_frames: 20000
mvrvm_rtol: 1.0e-5
mvrvm_max_candidates: 4000
moments: 1.0
moment_components: 400
n_latent: 5
n_basis: 150
occupancy: 2.0
occupancy_components: 128
