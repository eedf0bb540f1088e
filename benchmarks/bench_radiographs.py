"""Accuracy of the control points reconstructed from two radiographs, on the bundled
simulated radiographs of the lumbar CT (data/radiographs: 105 points of L1-L5, an EOS-like
slot scanner and a cone-beam pair, 0.6 mm detector pixels, source 1000 mm and detector
1300 mm from the isocentre).

1. exact annotations: largest 3D error (mm);
2. Gaussian pixel noise (0.5, 1 px) over ``--trials`` seeded trials: 3D error mean / RMS /
   p95 per landmark and per axis, beside the reported uncertainty, and its coverage (the
   share of errors within 1 and 2 reported sd per axis, and inside the 68.3 % / 95.4 %
   ellipsoids of the reported covariance);
3. sensitivity (exact annotations, wrong model): source distance 10 mm wrong, the lateral
   view 1-5 deg from orthogonal but assumed orthogonal, and patient motion between the two
   exposures of the cone-beam pair (1-5 mm, 1-3 deg), with the share of points the ray-gap
   bound refuses and the share of 20 noisy trials (1 px) in which the subject's chi-square
   test flags the pair (p < 0.001; 0.1 % of motion-free pairs are flagged);
4. end to end: the standard vertebrae personalised (kriging, the workflow's defaults) onto
   the reconstructed points against those personalised onto the true points, mean symmetric
   surface distance, per noise level.

DRRs carry no scatter, noise or overlapping soft tissue: real annotations are harder.

    .venv/bin/python benchmarks/bench_radiographs.py [--trials 40] [--out benchmarks/results]
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from vertebraflow.io.files import read_ply  # noqa: E402
from vertebraflow.anatomy import CONTROL_POINTS  # noqa: E402
from vertebraflow.io.control_points import read_points  # noqa: E402
from vertebraflow.personalisation.kriging import KrigingDeformation  # noqa: E402
from vertebraflow.personalisation.surface_distance import TriangleSurface  # noqa: E402
from vertebraflow.radiography.simulate import make_view, rotated, view_geometry  # noqa: E402
from vertebraflow.radiography.triangulate import triangulate  # noqa: E402
from vertebraflow.workflow.config import schema_defaults  # noqa: E402

DATA = REPO / "data" / "radiographs"
POS = {"frontal": "PA", "lateral": "LL"}
MODELS = {"eos": "eos", "cone": "projective"}
RADIOGRAPHY = schema_defaults()["radiography"]   # the workflow's max_ray_gap_mm, sigma_px
Q68, Q95 = chi2.ppf(0.683, 3), chi2.ppf(0.954, 3)


def truth():
    df = pd.read_csv(DATA / "truth.csv")
    return df, df[["x", "y", "z"]].to_numpy(float)


def iso_of(points):
    return np.round((points.min(0) + points.max(0)) / 2)


def pair(model, iso, lateral_deg=0.0, source_mm=None):
    g = {n: view_geometry(p, iso, source_to_isocenter_mm=source_mm) for n, p in POS.items()}
    if lateral_deg:
        g["lateral"] = rotated(g["lateral"], lateral_deg)
    return [make_view(MODELS[model], g[n]) for n in POS]


def solve(views, uvs_by_view, sigma):
    out = [triangulate(views, [uvs_by_view[0][i], uvs_by_view[1][i]], [sigma, sigma]) for i in range(len(uvs_by_view[0]))]
    return (np.array([o["xyz"] for o in out]), np.array([o["cov"] for o in out]),
            np.array([o["ray_gap_mm"] for o in out]), np.array([o["chi2"] for o in out]))


def noise_trials(model, df, pts, noise_px, trials, rng):
    views = pair(model, iso_of(pts))
    clean = [v.project(pts) for v in views]
    errs, covs = [], []
    for _ in range(trials):
        xyz, cov, _, _ = solve(views, [c + rng.normal(0, noise_px, c.shape) for c in clean], noise_px)
        errs.append(xyz - pts)
        covs.append(cov)
    e, c = np.concatenate(errs), np.concatenate(covs)
    names = np.tile(df["landmark"].to_numpy(), trials)
    sd = np.sqrt(np.einsum("nii->ni", c))
    maha = np.einsum("ni,nij,nj->n", e, np.linalg.inv(c), e)
    norm = np.linalg.norm(e, axis=1)
    rows = []
    for name in ["all"] + list(dict.fromkeys(df["landmark"])):
        m = np.ones(len(e), bool) if name == "all" else names == name
        rows.append({"model": model, "noise_px": noise_px, "landmark": name, "n": int(m.sum()),
                     "mean_3d_mm": norm[m].mean(), "rms_3d_mm": np.sqrt((norm[m] ** 2).mean()),
                     "p95_3d_mm": np.percentile(norm[m], 95),
                     **{f"rms_{a}_mm": np.sqrt((e[m, k] ** 2).mean()) for k, a in enumerate("xyz")},
                     **{f"p95_{a}_mm": np.percentile(np.abs(e[m, k]), 95) for k, a in enumerate("xyz")},
                     "reported_uncertainty_mm": np.sqrt((sd[m] ** 2).sum(1)).mean(),
                     "within_1sd": (np.abs(e[m]) <= sd[m]).mean(), "within_2sd": (np.abs(e[m]) <= 2 * sd[m]).mean(),
                     "in_68_ellipsoid": (maha[m] <= Q68).mean(), "in_95_ellipsoid": (maha[m] <= Q95).mean()})
    return rows


def sensitivity(df, pts, rng, bound=4.0, motion_trials=20):
    rows, iso = [], iso_of(pts)
    for model in MODELS:
        true = pair(model, iso)
        uvs = [v.project(pts) for v in true]
        xyz = solve(pair(model, iso, source_mm=1010.0), uvs, 1.0)[0]
        rows.append({"case": "source distance +10 mm (both views)", "model": model,
                     **_err(xyz - pts)})
        for deg in (1, 2, 3, 5):
            real = pair(model, iso, lateral_deg=deg)
            xyz, _, gap, _ = solve(true, [real[0].project(pts), real[1].project(pts)], 1.0)
            rows.append({"case": f"lateral {deg} deg off orthogonal, assumed orthogonal", "model": model,
                         **_err(xyz - pts), "refused_share": float((gap > bound).mean())})
    centre = pts.mean(0)
    views = pair("cone", iso)
    for kind, axis, amounts in [("shift", "x", (1, 3, 5)), ("shift", "y", (1, 3, 5)), ("shift", "z", (1, 3, 5)),
                                ("rotation", "x", (1, 2, 3)), ("rotation", "y", (1, 2, 3)), ("rotation", "z", (1, 2, 3))]:
        for amount in amounts:
            k = "xyz".index(axis)
            if kind == "shift":
                moved = pts + np.eye(3)[k] * amount
            else:
                moved = Rotation.from_rotvec(np.radians(amount) * np.eye(3)[k]).apply(pts - centre) + centre
            uvs = [views[0].project(pts), views[1].project(moved)]
            xyz, _, gap, _ = solve(views, uvs, 1.0)
            refused, flagged = [], []
            for _ in range(motion_trials):
                _, _, gap_n, c2 = solve(views, [u + rng.normal(0, 1.0, u.shape) for u in uvs], 1.0)
                refused.append((gap_n > bound).mean())
                flagged.append(chi2.sf(c2.sum(), len(c2)) < 1e-3)
            rows.append({"case": f"motion between exposures: {kind} {amount} {'mm' if kind == 'shift' else 'deg'} "
                                 f"along/about {axis}", "model": "cone", **_err(xyz - pts),
                         "max_ray_gap_mm": float(gap.max()), "refused_share_1px": float(np.mean(refused)),
                         "subject_flagged_share_1px": float(np.mean(flagged))})
    return rows


def _err(e):
    n = np.linalg.norm(e, axis=1)
    return {"mean_3d_mm": float(n.mean()), "max_3d_mm": float(n.max())}


def end_to_end(df, pts, trials, rng, noise_levels=(0.0, 0.5, 1.0)):
    rows, iso = [], iso_of(pts)
    views = pair("eos", iso)
    clean = [v.project(pts) for v in views]
    for level in dict.fromkeys(df["level"]):
        v, f = read_ply(REPO / "results" / "standard" / level / "mc.ply")
        initial = dict(read_points(REPO / "results" / "standard" / level / "landmarks.csv"))
        m = (df["level"] == level).to_numpy()
        names = df.loc[m, "landmark"].tolist()
        true = dict(zip(names, pts[m]))
        sample = v[np.random.default_rng(0).choice(len(v), 2000, replace=False)]
        for point_set, landmarks in (("six", CONTROL_POINTS), ("all 21", None)):
            ref_field = KrigingDeformation(initial, true, drift="constant", prealign="rigid", landmarks=landmarks)
            ref = TriangleSurface(ref_field.apply(v), f)
            ref_samples = ref_field.apply(sample)
            for noise_px in noise_levels:
                d = []
                for _ in range(1 if noise_px == 0 else trials):
                    uvs = [c[m] + rng.normal(0, noise_px, c[m].shape) for c in clean] if noise_px else [c[m] for c in clean]
                    xyz = solve(views, uvs, max(noise_px, 1.0))[0]
                    field = KrigingDeformation(initial, dict(zip(names, xyz)), drift="constant", prealign="rigid",
                                               landmarks=landmarks)
                    moved = TriangleSurface(field.apply(v), f)
                    d.append(np.r_[ref.distance(field.apply(sample)), moved.distance(ref_samples)].mean())
                rows.append({"level": level, "points": point_set, "noise_px": noise_px,
                             "mean_surface_distance_mm": float(np.mean(d)), "max_over_trials_mm": float(np.max(d))})
    return rows


def single_view(df, pts):
    """The demo's single-view points (transverse process tips, frontal only, 1 px noise) placed
    with the standard model of the level itself (here the truth) and of its neighbour (a real
    shape difference, as for a subject): error against the reported uncertainty."""
    from vertebraflow.radiography.reconstruct import reconstruct
    from vertebraflow.radiography.sheet import views_from_json

    views = views_from_json(DATA / "eos_geometry.json")[0]
    levels = list(dict.fromkeys(df["level"]))
    std = REPO / "results" / "standard"
    truth_of = {(r.level, r.landmark): p for r, p in zip(df.itertuples(), pts)}
    rows = []
    for label, partner in (("own level", {lv: lv for lv in levels}),
                           ("neighbouring level", {lv: levels[i + 1] if i + 1 < len(levels) else levels[i - 1]
                                                   for i, lv in enumerate(levels)})):
        out = reconstruct(DATA / "radiograph_demo.csv", views, {lv: std / partner[lv] / "landmarks.csv" for lv in levels},
                          max_ray_gap_mm=RADIOGRAPHY["max_ray_gap_mm"], default_sigma_px=RADIOGRAPHY["sigma_px"],
                          standard_meshes={lv: std / partner[lv] / "mc.ply" for lv in levels})
        for r in out:
            if r["views"] != "frontal+lateral":
                e = np.linalg.norm(np.array([r["x"], r["y"], r["z"]]) - truth_of[(r["level"], r["landmark"])])
                rows.append({"standard": label, "level": r["level"], "landmark": r["landmark"], "error_mm": e,
                             "reported_uncertainty_mm": r["uncertainty_mm"],
                             "on_surface": "meets the fitted standard's surface" in r["warnings"]})
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--e2e-trials", type=int, default=5)
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    args = ap.parse_args()
    logging.getLogger("vertebraflow").setLevel(logging.ERROR)  # the single-view warnings, once per point
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    df, pts = truth()
    rng = np.random.default_rng(19)
    exact = {}
    for model in MODELS:
        views = pair(model, iso_of(pts))
        exact[model] = float(np.abs(solve(views, [v.project(pts) for v in views], 1.0)[0] - pts).max())
    print("exact round trip, largest error (mm):", exact)
    acc = pd.DataFrame([r for model in MODELS for px in (0.5, 1.0) for r in noise_trials(model, df, pts, px, args.trials, rng)])
    acc.to_csv(out / "radiographs_accuracy.tsv", sep="\t", index=False, float_format="%.4g")
    print(acc[acc.landmark == "all"].to_string(index=False, float_format="%.3f"))
    sens = pd.DataFrame(sensitivity(df, pts, rng))
    sens.to_csv(out / "radiographs_sensitivity.tsv", sep="\t", index=False, float_format="%.4g")
    print(sens.to_string(index=False, float_format="%.3f"))
    e2e = pd.DataFrame(end_to_end(df, pts, args.e2e_trials, rng))
    e2e.to_csv(out / "radiographs_end_to_end.tsv", sep="\t", index=False, float_format="%.4g")
    print(e2e.groupby(["points", "noise_px"])["mean_surface_distance_mm"].agg(["mean", "max"]).to_string(float_format="%.3f"))
    (out / "radiographs_exact.json").write_text(json.dumps(exact, indent=1))
    sv = pd.DataFrame(single_view(df, pts))
    sv.to_csv(out / "radiographs_single_view.tsv", sep="\t", index=False, float_format="%.4g")
    print(sv.groupby("standard")[["error_mm", "reported_uncertainty_mm"]].agg(["mean", "max"]).to_string(float_format="%.2f"))


if __name__ == "__main__":
    main()
