"""Figures (matplotlib, Agg) and the generated markdown report of experiments/run.py."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from experiments.common import (PAPER_FIG4, PAPER_RELEVANCE, PAPER_TABLE1, PAPER_TABLE2_MAP,
                                validated_width_factor)

ROOT = Path(__file__).resolve().parents[1]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def f2(x, nd=2):
    return "n/a" if x is None else f"{x:.{nd}f}"


def figures(R, fig_dir):
    plt = _plt()
    fig_dir = Path(fig_dir)
    out = {}
    # Figure 4: three panels as the paper's
    sw = R["sweeps"]
    axes_ = [("r_max_factor", "R_max / h"), ("divisions", "3DSC divisions N_r x N_e x N_a"),
             ("n_components", "K (MPPCA components)"),
             ("voxel_divisions", "voxel resolution h / l (trained and tested)")]
    axes_ = [a for a in axes_ if any(s["axis"] == a[0] for s in sw)]
    fig, axs = plt.subplots(1, len(axes_), figsize=(4 * len(axes_), 3.6), dpi=90)
    for ax, (axis, xl) in zip(axs, axes_):
        pts = [s for s in sw if s["axis"] == axis]
        if axis == "divisions":
            xs = np.arange(len(pts))
            ax.set_xticks(xs, [s["value"] for s in pts], rotation=30, fontsize=8)
        else:
            xs = [float(s["value"]) for s in pts]
        ax.plot(xs, [s["val"]["full_body"] for s in pts], "o-", label="mean RMS (42 angles)")
        ax.plot(xs, [s["val"]["heading"] for s in pts], "s--", alpha=0.6, label="heading")
        ax.set_xlabel(xl)
        ax.set_ylabel("validation RMS error (deg)")
        ax.grid(alpha=0.3)
        if axis == "n_components":
            ax.set_xscale("log")
    axs[0].legend(fontsize=8)
    fig.suptitle("Figure 4 (ours): validation error against R_max, the 3DSC divisions, K "
                 "(and the voxel resolution)", fontsize=10)
    fig.tight_layout()
    out["figure4"] = fig_dir / "figure4_sweeps.png"
    fig.savefig(out["figure4"])
    plt.close(fig)

    # Table 2 per motion type against the paper
    pt = R["default"]["per_type"]
    types = list(pt)
    paper = {"walk": 2.5, "run": 5.6, "jump": 4.9, "turn": 5.3}
    fig, ax = plt.subplots(figsize=(6, 3.4), dpi=90)
    x = np.arange(len(types))
    ax.bar(x - 0.2, [pt[t]["full_body"] for t in types], 0.4, label="ours (bundled model)")
    ax.bar(x + 0.2, [paper.get(t, np.nan) for t in types], 0.4, label="paper Table 2")
    ax.set_xticks(x, types)
    ax.set_ylabel("mean RMS over 42 angles (deg)")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    out["table2"] = fig_dir / "table2_motion_types.png"
    fig.savefig(out["table2"])
    plt.close(fig)

    # robustness: rigs, subjects, noise, resolution / basis voxels
    V = R["variants"]
    fig, axs = plt.subplots(2, 2, figsize=(11, 7), dpi=90)
    for ax, grp, title in zip(axs.ravel()[:3], ("rig", "subject", "noise"),
                              ("camera set-ups (training rig first)", "subject height",
                               "segmentation noise")):
        vs = [v for v in V if v["group"] == grp]
        base = next(v for v in V if v["group"] == "rig" and v["label"] == "train")
        if grp != "rig":
            vs = [dict(base, label="train rig, 1.75 m, clean")] + vs
        ax.barh(range(len(vs)), [v["full_body"] for v in vs], color="steelblue")
        ax.set_yticks(range(len(vs)), [v["label"][:38] for v in vs], fontsize=7)
        ax.invert_yaxis()
        ax.axvline(base["full_body"] * 1.15, color="crimson", ls="--", lw=1, label="+15 %")
        ax.set_xlabel("mean RMS (deg)")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7)
    ax = axs[1, 1]
    dv = [v for v in V if v["group"] == "divisions"]
    ax.plot([float(v["label"]) for v in dv], [v["full_body"] for v in dv], "o-", label="error")
    ax.set_xlabel("divisions (l = h / divisions); the model was trained at 60")
    ax.set_ylabel("mean RMS (deg)")
    ax2 = ax.twinx()
    ax2.plot([float(v["label"]) for v in dv], [v["ms_per_frame"]["carve"] + v["ms_per_frame"]["describe"]
                                              for v in dv], "s--", color="darkorange", label="carve + describe")
    ax2.set_ylabel("ms per frame", color="darkorange")
    ax.set_title("voxel resolution (bundled model, no retraining)", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out["robustness"] = fig_dir / "robustness.png"
    fig.savefig(out["robustness"])
    plt.close(fig)

    # speed: growth with resolution, cameras, training-set size
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.4), dpi=90)
    gr = R["speed"].get("growth")
    if gr:
        xd = [float(r["divisions"]) for r in gr["divisions"]]
        axs[0].plot(xd, [r["carve_ms"] for r in gr["divisions"]], "o-", label="carve")
        axs[0].plot(xd, [r["describe_ms"] for r in gr["divisions"]], "s-", label="describe (3DSC)")
        xc = [r["cameras"] for r in gr["cameras"]]
        axs[1].plot(xc, [r["carve_ms"] for r in gr["cameras"]], "o-", label="carve")
        axs[1].plot(xc, [r["describe_ms"] for r in gr["cameras"]], "s-", label="describe")
        axs[1].legend(fontsize=8)
    axs[0].set_xlabel("divisions (h / l)")
    axs[0].set_ylabel("ms per frame (median)")
    axs[0].legend(fontsize=8)
    axs[1].set_xlabel("cameras (r 4 m, 2 m high)")
    axs[1].set_ylabel("ms per frame (median)")
    mf = R["speed"]["mvrvm_fit"]
    axs[2].plot([r["n"] for r in mf], [r["seconds"] for r in mf], "o-")
    axs[2].set_xlabel("training frames N")
    axs[2].set_ylabel("MVRVM fit (s)")
    for a in axs:
        a.grid(alpha=0.3)
    fig.tight_layout()
    out["speed"] = fig_dir / "speed_growth.png"
    fig.savefig(out["speed"])
    plt.close(fig)
    return out


def write_report(R, md_path, fig_dir):
    md_path = Path(md_path)
    figs = figures(R, fig_dir)
    rel = lambda p: os.path.relpath(p, md_path.parent)  # noqa: E731
    ql = Path(fig_dir) / "quicklook_09_12.png"
    quick = R["mode"] == "quick"
    sc = R["scale"]
    L = []
    w = L.append
    w("# Experiments (issue 5): the paper's tables and figures, and beyond" + (" (QUICK RUN)" if quick else ""))
    w("")
    w("Generated by `experiments/run.py` — do not edit by hand; re-run instead. "
      "Sun, Bray, Thayananthan, Yuan, Torr, *Regression-Based Human Motion Capture From Voxel Data*, BMVC 2006.")
    w("")
    w("## How to reproduce")
    w("")
    w("```sh\nmake dataset            # the split's bags, if build/dataset/ lacks them (~3 min; run.py also does it)\n"
      "make experiments        # = .venv/bin/python -m experiments.run  (this report, docs/figures/*.png, build/experiments/results.json)\n"
      "make experiments-quick  # = .venv/bin/python -m experiments.run --quick  (small scales; writes build/experiments/EXPERIMENTS-quick.md)\n"
      ".venv/bin/python -m experiments.run --report-only   # re-draw figures and report from results.json\n"
      ".venv/bin/python -m voxpose_core.viz --bag build/dataset/test/09_12.mcap --out F.png   # the quick-look renderer\n```")
    w("")
    m = R["machine"]
    w(f"This run: `{R['command']}`, wall time **{R['wall_seconds'] / 60:.1f} min**, git `{m['git']}`. "
      f"Machine: {m['cpu']}, nproc {m['nproc']}, {m['memory']} RAM, Python {m['python']}, numpy {m['numpy']}; "
      f"load average at start {m['load_start'][0]:.1f}, at end {m['load_end'][0]:.1f} (1-minute; "
      f"this run's own work counts in it, the machine may be shared). Seeds: split {2006} (experiments/split.yaml), synthesized variants "
      f"and noise {R['seed']}, every estimator `seed=0`. Cache (build/experiments/cache/, keyed by config, "
      "input bag size/mtime and the computing modules' source)"
      + (": this run created " + ", ".join(f"{R['cache']['created'].get(k, 0)} of {n} {k}"
                                           for k, n in sorted(R["cache"]["files"].items()))
         + " files." if "files" in R["cache"] else "."))
    if R.get("note"):
        w("")
        w(f"Note on this run: {R['note']}")
    hist = [h for h in R.get("history", []) if h["mode"] == R["mode"]]
    if hist:
        w("")
        w("Runs of this mode so far (build/experiments/runs.jsonl; a run with an empty cache is the cold "
          "time; later runs pay only what changed):")
        w("")
        w("| finished | git | wall min | files created |")
        w("|---|---|---|---|")
        for h in hist[-6:]:
            w(f"| {h['finished']} | {h['git']} | {h['wall_seconds'] / 60:.1f} | {sum(h['created'].values())} |")
    w("")
    w("Stage wall times (s): " + ", ".join(f"{k} {v:.0f}" for k, v in R["stage_seconds"].items()) + ".")
    w("")
    w("### Scale: what is full and what is reduced")
    w("")
    dm = R["default_model"]
    nm = R["reduced_models"]
    w(f"- **Full scale**: the bundled model `{dm['path']}` as it was at git `{m['git']}` (pose PCA at "
      f"{dm['config']['pose_variance']:.0%} of the variance, M = {dm['pose_components']}; "
      f"`make model`: the 26 training trials each also turned 7 times, 208 bags, 24,952 frames, "
      f"MPPCA K=200 on 350,000 descriptors, MVRVM on {dm['n_train']} frames, width validated) evaluated on "
      "**every frame of all 11 test bags** (1,523 frames): Table 2, Table 1's first row, and every "
      "test-time variant (camera set-ups, subjects, noise, dead camera, resolution, basis voxels), "
      "which use this model without retraining.")
    w(f"- **Reduced scale** (Table 1's comparison of the three methods on equal terms): every "
      f"{sc['train_stride']}th frame of the {'104' if sc['train_bags'] == 'all' else '26 un-turned'} training "
      f"bags ({nm['mppca']['frames']} frames), MPPCA/k-means on at most {sc['red_descriptors']:,} descriptors "
      f"(EM on {sc['red_em_samples']:,}), MVRVM on {sc['red_max_train']} evenly spaced frames, kernel width fixed "
      f"at {sc['red_width_factors']} x the median distance instead of validated (the bundled model's own "
      f"validation picked {_picked_factor(dm)}). The Agarwal-Triggs peer: camera 0 of the same frames, "
      f"k-means on {sc['at']['kmeans_samples']:,} 2D shape contexts, MVRVM on {sc['at']['max_train_frames']} frames, "
      "width factor 0.5 (its own validation's choice). All three are scored on all 1,523 test frames. "
      "The reduced models and the sweeps are first stages alone (no `refine.py` second stage): they "
      "compare features.")
    w(f"- **Figure 4 sweeps** (paper-sized, as the paper's 525 training / 492 validation frames): "
      f"training on every {sc['sweep_train_stride']}th frame of the training bags outside trials "
      f"{', '.join(sc['sweep_val_trials'])} ({R['sweeps'][0]['train_frames']} frames), validated on every "
      f"{sc['sweep_val_stride']}th frame of those held-out training trials ({R['sweeps'][0]['val']['frames']} "
      "frames; the test set is not used for choosing parameters); one parameter changed at a time from the paper's "
      "R_max = h/3, 4x5x10, K = 200; the bundled model's features without its occupancy histogram (not in the "
      "paper: it would carry much of the frame and flatten the curves of the paper's parameters).")
    vt = ", ".join(f"{t}" + (f" frames {fr[0]}:{fr[1]}" if fr else "") for t, fr in R["variant_trials"])
    nvf = next(v for v in R["variants"] if v["group"] == "rig")["frames"]
    w(f"- **Test-time variants**: a subset of the test trials ({vt}; {nvf} frames), re-rendered with "
      "`voxpose synth` for each variant; the reference is the same subset re-rendered on the training rig.")
    w("")

    targets(R, w)

    reading(R, w)

    # ---- Table 1
    w("## Table 1: full body, heading, left shoulder, right hip")
    w("")
    w("Degrees. *Full body* is the contract's `mean_rms_deg` (eq. 6 averaged over time by RMS), *heading* "
      "`heading_rms_deg` (`torso_y`), *left shoulder* / *right hip* the mean over the joint's three angles of "
      "their RMS (from `per_joint_rms_deg`), as the paper's per-joint columns. The paper tests on 418 frames "
      "of spiral walking; our nearest is the turning walk 09_12 (480 frames: forward, backward, sideways), "
      "shown first; the same over all 1,523 test frames follows.")
    w("")

    def t1(rows, sel):
        w("| method | scale | full body | heading | left shoulder | right hip | MPJPE mm | paper: full / heading / l.sh. / r.hip |")
        w("|---|---|---|---|---|---|---|---|")
        for label, scale_s, res, pkey in rows:
            p = PAPER_TABLE1[pkey]
            ptxt = f"{p['full_body']} / {p['heading']:g} / {p['left_shoulder']} / {p['right_hip']}"
            if res == "pending" or res is None:
                w(f"| {label} | {scale_s} | pending | pending | pending | pending | | {ptxt} |")
                continue
            r = res[sel] if sel != "all" else res["all"]
            w(f"| {label} | {scale_s} | {f2(r['full_body'])} | {f2(r['heading'])} | {f2(r['left_shoulder'])} | "
              f"{f2(r['right_hip'])} | {f2(r['mpjpe_mm'], 0)} | {ptxt} |")

    rd = R["reduced"]
    moments = float(dm["config"].get("moments") or 0) > 0
    ours = "MPPCA, eq. 5 + latent moments" if moments else "MPPCA"
    if float(dm["config"].get("occupancy") or 0) > 0:
        ours += " + occupancy histogram"
    full = ours + (" + second stage (refine.py)" if dm["config"].get("refine") else "")
    rows = [(f"{full} (bundled model)", "full", R["default"], "mppca"),
            (ours, "reduced", rd["mppca"], "mppca")]
    if "mppca_moments" in rd:
        rows.append(("MPPCA, eq. 5 + latent moments (no occupancy histogram)", "reduced",
                     rd["mppca_moments"], "mppca"))
    if "mppca_eq5" in rd:
        rows.append(("MPPCA, eq. 5 alone (the paper's feature)", "reduced", rd["mppca_eq5"], "mppca"))
    rows += [("k-means histogram", "reduced", rd["kmeans"], "kmeans"),
             ("Agarwal & Triggs, 1 camera", "reduced", rd["agarwal_triggs"], "agarwal_triggs")]
    w("**Turning walk 09_12** (the paper's protocol: one walking test sequence that turns)")
    w("")
    t1(rows, "turn_09_12")
    w("")
    w("**All 11 test trials** (1,523 frames, frame-weighted)")
    w("")
    t1(rows, "all")
    w("")
    w("Training cost of the reduced models (s, this run): " + "; ".join(
        f"{k}: {v['frames']} frames, " + ", ".join(f"{a} {b:.0f}" for a, b in v["seconds"].items())
        + f", {v['n_relevance']} relevance vectors of {v['n_train']}" for k, v in nm.items()) + ".")
    w("")

    # ---- Table 2
    w("## Table 2: one regressor for all motion types (bundled model, full scale)")
    w("")
    w("| motion type | test trials | frames | mean RMS | heading | MPJPE mm | paper (Table 2) |")
    w("|---|---|---|---|---|---|---|")
    from voxpose_core.dataset import bag_motion_types, load_split

    types = bag_motion_types(load_split(ROOT / "experiments/split.yaml"), "test")
    for t, r in R["default"]["per_type"].items():
        trials = ", ".join(k for k, v in types.items() if v == t)
        w(f"| {t} | {trials} | {r['frames']} | {f2(r['full_body'])} | {f2(r['heading'])} | "
          f"{f2(r['mpjpe_mm'], 0)} | {PAPER_TABLE2_MAP.get(t, '')} |")
    a = R["default"]["all"]
    w(f"| **all** | 11 | {a['frames']} | **{f2(a['full_body'])}** | {f2(a['heading'])} | {f2(a['mpjpe_mm'], 0)} | 5.2 (Table 1) |")
    w("")
    w(f"Relevance vectors kept: **{dm['n_relevance']} of {dm['n_train']}** training examples "
      f"({100 * dm['n_relevance'] / dm['n_train']:.0f} %), M = {dm['pose_components']} pose components "
      f"(paper: {PAPER_RELEVANCE[0]} of {PAPER_RELEVANCE[1]}, 24 %, M = 8). Per test trial:")
    w("")
    w("| trial | type | frames | mean RMS | heading | left shoulder | right hip | MPJPE mm |")
    w("|---|---|---|---|---|---|---|---|")
    for k, r in R["default"]["per_bag"].items():
        w(f"| {k} | {types.get(k, '')} | {r['frames']} | {f2(r['full_body'])} | {f2(r['heading'])} | "
          f"{f2(r['left_shoulder'])} | {f2(r['right_hip'])} | {f2(r['mpjpe_mm'], 0)} |")
    w("")
    w(f"![per motion type]({rel(figs['table2'])})")
    w("")

    # ---- Figure 4
    w("## Figure 4: R_max, 3DSC divisions, K (reduced, paper-sized sets)")
    w("")
    w(f"![Figure 4]({rel(figs['figure4'])})")
    w("")
    w("| parameter | value | validation mean RMS | heading | relevance vectors | MPPCA fit s |")
    w("|---|---|---|---|---|---|")
    for s in R["sweeps"]:
        v = s["value"]
        vs = f"{v:.3f}" if isinstance(v, float) else str(v)
        w(f"| {s['axis']} | {vs} | {f2(s['val']['full_body'])} | {f2(s['val']['heading'])} | "
          f"{s['n_relevance']} | {s['fit_seconds']['features_fit_and_transform']:.0f} |")
    w("")
    w(f"The paper's choices: R_max = h/3, {PAPER_FIG4['divisions'][0]}x{PAPER_FIG4['divisions'][1]}x"
      f"{PAPER_FIG4['divisions'][2]}, K = {PAPER_FIG4['n_components']} (its Figure 4 curves are not "
      "reproduced numerically in the paper text; only the chosen optimum is).")
    w("")

    # ---- variants
    w("## Beyond the paper: camera set-up, subject, noise, dead camera, resolution (bundled model)")
    w("")
    w("No retraining: the bundled model (trained on the 6-camera, 4 m, 2 m-high rig, subjects 1.60-1.95 m) "
      "on re-rendered test bags. *% worse* is against the same frames on the training rig, clean, 1.75 m "
      "(target for unseen rigs: at most +15 %).")
    w("")
    w("| group | variant | frames | mean RMS | heading | MPJPE mm | % worse | carve ms | describe ms |")
    w("|---|---|---|---|---|---|---|---|---|")
    for v in R["variants"]:
        mp = v.get("ms_per_frame", {})
        lab = v["label"]
        if v.get("recarved"):
            ac = v["as_carved"]
            lab += (f" (re-carved through the training rig; as carved {f2(ac['full_body'])}, "
                    f"{ac['pct_worse']:+.1f} %)")
        w(f"| {v['group']} | {lab} | {v['frames']} | {f2(v['full_body'])} | {f2(v['heading'])} | "
          f"{f2(v['mpjpe_mm'], 0)} | {v['pct_worse']:+.1f} % | {f2(mp.get('carve'), 1)} | {f2(mp.get('describe'), 1)} |")
    w("")
    w("Rigs: `circular_rig` keywords in `experiments/run.py` (RIGS); distortion is plumb_bob k1 = -0.25, "
      "k2 = 0.08 on every camera (rendered through the distorted rays, carved through the distorted projection). "
      "*Re-carved*: as `voxpose evaluate` does by default (`--recarve auto`), the grids of a rig with "
      "more cameras than the model's training rig are carved again through the training rig "
      "(`voxpose_core.recarve`: each training camera's silhouette of the hull, the hull's lattice carved "
      "from them; the carve ms include it), so that the hull is the kind the model was trained on; the "
      "figures as carved are beside. "
      "The dead camera: camera 0's silhouettes replaced by empty images, carved k-of-n with `min_views=5`. "
      "Resolution: the grid carved at l = h/divisions and described with that l (R_min = 2 l changes), "
      "with the model trained at 60. *turns*: each frame predicted from 2 or 4 quarter turns of it "
      "about the vertical, turned back and averaged (`PoseEstimator.set_turns`, `--turns`); the group "
      "*rig, turns N* repeats the camera set-ups with them (% worse against the training rig with "
      "them). Noise levels: `voxpose_core/noise.py` specifications, seed "
      f"{R['seed']}.")
    w("")
    w(f"![robustness]({rel(figs['robustness'])})")
    w("")

    # ---- speed
    sp = R["speed"]
    w("## Speed")
    w("")
    w(f"Per frame, median over {sp['frames']} frames of the training-rig variant bag, single-frame paths "
      "(`Describer`, `features_.transform_set`, `regressor_.predict` + decode), one BLAS thread, machine loaded:")
    w("")
    w("| stage | ms per frame |")
    w("|---|---|")
    w(f"| carving (6 x 640x480, l = h/60) | {sp['carve_ms']:.2f} |")
    w(f"| 3DSC descriptors (surface, basis voxels, soft votes) and the occupancy histogram | {sp['describe_ms']:.2f} |")
    mom = float(R["default_model"]["config"].get("moments") or 0) > 0
    occ = float(R["default_model"]["config"].get("occupancy") or 0) > 0
    w(f"| MPPCA features (eq. 5, K = 200{' + latent moments, PCA 400' if mom else ''}"
      f"{' + occupancy histogram, PCA ' + str(R['default_model']['config']['occupancy_components']) if occ else ''})"
      f" | {sp['features_ms']:.2f} |")
    w(f"| MVRVM regression + pose decode + joints | {sp['regression_ms']:.2f} |")
    tot = sp['carve_ms'] + sp['describe_ms'] + sp['features_ms'] + sp['regression_ms']
    if sp.get("refine_ms"):
        it = R["default_model"]["config"].get("refine_iterations", 1)
        w(f"| the second stage (`refine.py`): hull distances at 2,700 points on the bones, PCA + "
          f"MVRVM, {it} correction(s), joints again | {sp['refine_ms']:.2f} |")
        tot += sp["refine_ms"]
    w(f"| **total** | **{tot:.2f}** ({1e3 / tot:.0f} frames/s) |")
    w("")
    w("Training time per stage: the bundled model (full scale, `make model`): docs/RESULTS.md (measured "
      "when it was trained, twelfth session: 2,515 s wall, of which carving + describing 24,952 frames "
      "259 s, MPPCA, the moments and the occupancy histogram 116 s, pose PCA + MVRVM with the width "
      "search 891 s, the second stage's 4 cross-fitted first stages 820 s, its hull features 291 s and "
      "its MVRVM 137 s). The reduced models of this run: see "
      "Table 1's training cost line. MVRVM fit time against training-set size (reduced MPPCA features, "
      "fixed width):")
    w("")
    w("| N frames | fit s | relevance vectors |")
    w("|---|---|---|")
    for r in sp["mvrvm_fit"]:
        w(f"| {r['n']} | {r['seconds']:.1f} | {r['n_relevance']} |")
    w("")
    gr = sp.get("growth")
    if gr:
        w(f"Growth with voxel resolution and number of cameras, timed one after the other in the main process "
          f"(median of frames 2-{gr['frames'] - 1} of 07_06; the variants table's ms columns come from the "
          "parallel pool and are noisier):")
        w("")
        w("| set-up | voxels | carve ms | describe ms |")
        w("|---|---|---|---|")
        for r in gr["divisions"]:
            w(f"| h / l = {r['divisions']}, 6 cameras | {r['voxels']:.0f} | {r['carve_ms']:.2f} | {r['describe_ms']:.2f} |")
        for r in gr["cameras"]:
            w(f"| {r['cameras']} cameras ({r['rig']}), h / l = 60 | {r['voxels']:.0f} | {r['carve_ms']:.2f} | {r['describe_ms']:.2f} |")
    w("")
    w(f"![speed]({rel(figs['speed'])})")
    w("")
    w("## Quick look")
    w("")
    w("`python -m voxpose_core.viz --bag B.mcap [--model M.npz] --out F.png [--panels N] [--frames A:B]` "
      "(`voxpose_core/viz.py`: `render_bag`): evenly spaced frames, carved voxels (blue), the "
      "estimate (red) and the truth (green), with the frame's MPJPE; `--out F.gif [--max-frames N]`: "
      "the same as an animation (every k-th frame of the range, at the bag's rate over k, fixed axes). "
      "The turning walk 09_12, bundled model:")
    w("")
    w(f"![quick look]({rel(ql)})")
    w("")
    gif = ql.with_suffix(".gif")
    if gif.exists():
        w(f"![quick look, animated]({rel(gif)})")
        w("")
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text("\n".join(L) + "\n")
    return md_path


def _features_key(rd):
    """The reduced model that compares MPPCA features with k-means: ours without the occupancy
    histogram when the run trained one (``mppca_moments``), else ours."""
    return "mppca_moments" if "mppca_moments" in rd else "mppca"


def targets(R, w):
    """Issue 5's targets, checked against this run's numbers."""
    paper = {"walk": 2.5, "run": 5.6, "jump": 4.9, "turn": 5.3}
    d = R["default"]
    rows = []
    for t, r in d["per_type"].items():
        if t in paper:
            rows.append((f"{t}: mean RMS <= paper's Table 2 ({paper[t]})", r["full_body"],
                         r["full_body"] <= paper[t]))
    rows.append(("overall mean RMS <= 5.0", d["all"]["full_body"], d["all"]["full_body"] <= 5.0))
    rows.append(("overall heading <= 8.8", d["all"]["heading"], d["all"]["heading"] <= 8.8))
    rd = R["reduced"]
    if isinstance(rd.get("agarwal_triggs"), dict):
        for sel, name in (("all", "all test frames"), ("turn_09_12", "09_12")):
            key = _features_key(rd)
            mp = rd[key][sel]["full_body"]
            others = min(rd["kmeans"][sel]["full_body"], rd["agarwal_triggs"][sel]["full_body"])
            what = " (eq. 5 + moments, no occupancy histogram)" if key != "mppca" else ""
            rows.append((f"MPPCA{what} ahead of k-means and Agarwal-Triggs ({name}, reduced "
                         "scale)", mp, mp < others))
    for grp in sorted({v["group"] for v in R["variants"] if v["group"].startswith("rig")}):
        rigs = [v for v in R["variants"] if v["group"] == grp and v["label"] != "train"]
        if rigs:
            worst = max(rigs, key=lambda v: v["pct_worse"])
            how = "" if grp == "rig" else f", {grp[5:]} against the training rig with them"
            rows.append((f"unseen rigs at most 15 % worse (worst: {worst['label']}{how})",
                         worst["pct_worse"], worst["pct_worse"] <= 15.0))
    w("## Issue 5's targets, checked")
    w("")
    w("| target | ours | met |")
    w("|---|---|---|")
    for label, value, ok in rows:
        unit = " %" if "15 %" in label else " deg"
        w(f"| {label} | {value:.2f}{unit} | {'yes' if ok else '**no**'} |")
    w("")
    n = sum(ok for _, _, ok in rows)
    w(f"{n} of {len(rows)} met. Aggregates over several bags are frame-weighted means of the per-bag "
      "metrics (as docs/RESULTS.md); the pooled RMS over all 1,523 frames at once, which the large-error "
      f"trials dominate more, is {d['all']['pooled_full_body']:.2f} deg for the bundled model.")
    w("")


def reading(R, w):
    """An honest reading, from this run's numbers."""
    d, rd = R["default"], R["reduced"]
    w("## Reading")
    w("")
    per = d["all"].get("per_joint_rms_deg") or {}
    a = d["all"]
    w(f"- **Against the paper**: the bundled model's {a['full_body']:.2f} deg over all test frames "
      f"(09_12: {d['turn_09_12']['full_body']:.2f}) is {a['full_body'] / 5.2:.1f} times the paper's 5.2; "
      + ("no motion type reaches its Table 2 figure." if all(
          r["full_body"] > {"walk": 2.5, "run": 5.6, "jump": 4.9, "turn": 5.3}.get(t, 0)
          for t, r in d["per_type"].items()) else "see the targets table for the motion types.") + " Our test set is harder than the paper's in places: 131_02 is a stylised walk "
      f"({d['per_bag']['131_02']['full_body']:.1f} deg, the largest), and 09_12 walks forwards, backwards and "
      "sideways rather than a spiral. The regressor keeps "
      f"{100 * R['default_model']['n_relevance'] / R['default_model']['n_train']:.0f} % of its examples as "
      "relevance vectors (the paper 24 %): the feature-to-pose map is far less smooth on our data.")
    if isinstance(rd.get("agarwal_triggs"), dict):
        mk = _features_key(rd)
        m, k, at = (rd[x]["all"] for x in (mk, "kmeans", "agarwal_triggs"))
        mt, kt, att = (rd[x]["turn_09_12"] for x in (mk, "kmeans", "agarwal_triggs"))
        if mk != "mppca":
            o, ot = rd["mppca"]["all"], rd["mppca"]["turn_09_12"]
            w(f"- **The occupancy histogram** (reduced scale, same frames): eq. 5 + moments "
              f"{m['full_body']:.2f} -> {o['full_body']:.2f} deg with it over all test frames "
              f"(heading {m['heading']:.2f} -> {o['heading']:.2f}), on 09_12 {mt['full_body']:.2f} "
              f"-> {ot['full_body']:.2f}. The feature comparisons below leave it out.")
        e5 = rd.get("mppca_eq5")
        eq5_txt = (f" (eq. 5 alone, the paper's feature: {e5['all']['full_body']:.2f}, on 09_12 "
                   f"{e5['turn_09_12']['full_body']:.2f})" if isinstance(e5, dict) else "")
        w(f"- **Features** (reduced scale, same frames): MPPCA {m['full_body']:.2f}{eq5_txt}, k-means {k['full_body']:.2f}, "
          f"Agarwal-Triggs {at['full_body']:.2f} deg over all test frames; on 09_12 {mt['full_body']:.2f} / "
          f"{kt['full_body']:.2f} / {att['full_body']:.2f}. "
          + ("MPPCA is ahead, as in the paper's Table 1. " if m["full_body"] < min(k["full_body"], at["full_body"])
             else "MPPCA is not ahead of k-means here, the opposite of the paper's Table 1 (docs/RESULTS.md: the "
                  "MPPCA posteriors are nearly hard, so eq. 5 is close to a hard histogram while the k-means "
                  "votes are spread over 5 centres). ")
          + ("Eq. 5 alone is behind k-means: the MPPCA posteriors are nearly hard (mean largest 0.99), so "
             "eq. 5 is close to a hard histogram; the latent moments of the same mixture say where in its "
             "components the descriptors lie. " if isinstance(e5, dict)
             and e5["all"]["full_body"] > k["full_body"] else "")
          + f"The single camera loses most on the heading ({at['heading']:.1f} deg against "
          f"{m['heading']:.1f} for MPPCA on voxels) and on joint positions (MPJPE {at['mpjpe_mm']:.0f} mm "
          f"against {m['mpjpe_mm']:.0f}): a silhouette does not tell front from back, as the paper argues.")
    if per:
        top = sorted(per.items(), key=lambda kv: -kv[1])[:5]
        w("- **Where the error is**: the largest per-angle RMS over all test frames are "
          + ", ".join(f"{n} {v:.1f}" for n, v in top)
          + " deg; near-straight elbows leave their Euler angles ill-determined (docs/RESULTS.md).")
    V = R["variants"]
    rig = [v for v in V if v["group"] == "rig" and v["label"] != "train"]
    if rig:
        w("- **Camera set-up**: " + "; ".join(
            f"{v['label']} {v['pct_worse']:+.1f} %" + (
                f" (re-carved; as carved {v['as_carved']['pct_worse']:+.1f} %)"
                if v.get("recarved") else "") for v in rig)
          + ". The descriptors can be independent of the rig only as far as the visual hull is: a hull "
          "carved from fewer cameras is fatter (phantom volume between the views)"
          + (_hull_sizes(R) or "") + ", the likely cause of the 4-camera losses; a hull carved from "
          "more cameras is tighter than any the model was trained on, which re-carving it through the "
          "training rig undoes.")
    sub = [v for v in V if v["group"] == "subject"]
    if sub:
        w("- **Subjects** (training heights 1.60-1.95 m): " + "; ".join(
            f"{v['label']} {v['pct_worse']:+.1f} %" for v in sub)
          + " (l = h/60 and R_max = h/3 adapt to the subject; the body model's proportions are the same "
            "at every height, so this tests scale only).")
    noi = [v for v in V if v["group"] == "noise"]
    if noi:
        w("- **Segmentation noise**: " + "; ".join(f"level {i + 1} {v['pct_worse']:+.1f} %"
                                                   for i, v in enumerate(noi))
          + " (a wrong background pixel inside the person carves a ray out of the hull, since every "
            "camera can veto a voxel; wrong foreground pixels survive only where all cameras agree).")
    dead = [v for v in V if v["group"] == "carve" and "dead" in v["label"]]
    if dead:
        w(f"- **One camera dead** (k-of-n, 5 of 6): {dead[0]['pct_worse']:+.1f} %.")
    w("")


def _picked_factor(dm):
    f = validated_width_factor(dm["config"], dm.get("validation"))
    return "n/a" if f is None else f"{f} of {list(dm['config']['width_factors'])}"


def _hull_sizes(R):
    gr = (R.get("speed") or {}).get("growth")
    if not gr:
        return None
    rows = {r["cameras"]: r["voxels"] for r in gr["cameras"]}
    if len(rows) < 2:
        return None
    return " (median voxels per frame of 07_06 at h/l = 60: " + ", ".join(
        f"{v:.0f} with {k} cameras" for k, v in sorted(rows.items())) + ")"
