# The bundled default model, voxpose_core/data/models/default.npz: `make model`
# (experiments/split.yaml's 26 training trials, each also rendered turned about the vertical 7
# times -- `python -m voxpose_core.dataset --yaw-copies 7`, 208 bags, 24,952 frames).
# The settings of experiments/accurate_model.yaml (the default of the seventh and eighth
# sessions, bundled as accurate.npz; the reasons for each setting are given there) with two
# changes that shorten a frame (ninth session):
#   n_latent 5: 5 latent dimensions per MPPCA component instead of 10 (the paper gives no q):
#     the mixture's projection product and the latent moments halve;
#   n_basis 150: 150 basis voxels instead of the paper's 200: the 3DSC and the features shrink.
# Measured, trained on the same 24,952 frames (docs/RESULTS.md): test 7.27 -> 7.37 deg mean RMS
# (heading 4.67 -> 4.90, MPJPE 63 -> 64 mm), validation 9.11 -> 9.14; voxels -> pose 10.4 / 8.8
# -> 7.3 / 6.4 ms CPU (bench/bench_estimator.py, the two models alternated); live capture ->
# JointState 15 / 26 -> 18 / 18 ms median (bench/bench_pipeline_live.py, alternated, the machine
# slowing between runs). Training 21 min 40 s wall (28 min 16 s), 15.8 MB (18.7).
width_factors: [0.5, 0.7]
pose_variance: 0.98
max_train_frames: 25000
mvrvm_rtol: 1.0e-5
mvrvm_max_candidates: 6000
moments: 1.0
moment_components: 400
occupancy: 2.0
occupancy_components: 128
n_latent: 5
n_basis: 150
# Eleventh session: the second stage (voxpose_core/refine.py): the hull sampled along the first
# stage's estimated bones -> the pose's correction, an MVRVM on 128 directions of 2,700 signed
# distances, trained on every frame at the first stage's estimate and at 3 perturbations of its
# truth (8 degrees per angle, 3 cm); in that session applied twice (the second time from the
# hull at the pose the first correction gave: chosen on perturbed frames of held-out training
# trials, 7.96 degrees uncorrected, 6.68, 6.15, 6.23 after 1, 2, 3). See docs/RESULTS.md
# (Refinement).
refine: true
refine_components: 128
refine_width: 0.5
refine_candidates: 3000
refine_perturbations: 3
refine_perturbation_deg: 8.0
refine_perturbation_m: 0.03
# Twelfth session: the refiner learns from the first stage's errors on trials it has not seen:
# every training trial's frames estimated by a first stage fitted without a quarter of the
# trials (4 folds by trial, at the chosen width), not by the model's own in-sample estimates
# (3.7 degrees in-sample against 7-8 on unseen trials), and it is applied once. Chosen on
# held-out trials (fold 4: the refiner trained on the other three folds' frames, scored from
# the first stage fitted without them, 8.03 degrees): in-sample-trained 7.40 / 7.48 after 1 / 2
# corrections, cross-fitted 7.33 / 7.74. See docs/RESULTS.md (Refinement).
refine_folds: 4
refine_iterations: 1
