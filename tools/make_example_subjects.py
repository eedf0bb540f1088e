"""Write the bundled example subjects' final control points and config/subjects.tsv.

Run after the standard models' landmarks exist (the Makefile target
``make example-subjects`` does both):

    make example-subjects   (the landmarks of L1-L5, then this script)

paper_subject1 (L2), paper_subject2 (L1)
    The paper's Tables 2 and 3 (data/control_points/paper_subject{1,2}.csv) give initial
    points on the paper's model and final points from stereo-radiography, in the paper's
    own frame (not mm of our CT), with its names, read through the documented mapping
    (front = superior, back = inferior, the paper's left = the patient's right;
    vertebraflow.anatomy.PAPER_NAMES). A similarity (Umeyama: scale, rotation,
    translation) maps the paper's initial points onto our detected points of the level
    (RMS ~5-6 mm); the subject's *displacements* (final - initial) are carried through its
    scale and rotation and added to our points (``transfer="displacement"``), so the
    misfit between the two standard models does not enter.
scoliosis_demo (L1-L5)
    Each whole level rotated about its own superior axis (axial rotation towards the
    convexity, 15 deg at the apex L3, 7.5 at L2/L4), then about the patient's AP axis
    (+12.5 deg at L1 to -12.5 deg at L5: a C curve convex to the left), then shifted
    along the curve (tools/example_subjects.py: scoliosis_demo_final_points); all its control
    points (the six and the extended set) are written. truth.json holds the imposed
    angles and the indices by their definitions on the rotated standard geometry.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from vertebraflow.io import read_ply, write_json  # noqa: E402
from vertebraflow.anatomy import CONTROL_POINTS  # noqa: E402
from vertebraflow.io.control_points import read_points, write_csv  # noqa: E402
from example_subjects import paper_subject_fit, scoliosis_demo_final_points  # noqa: E402

OUT = REPO / "data" / "subjects"
COBB_DEG = 25.0
APEX_ROTATION_DEG = 15.0


def standard(level, name):
    return REPO / "results" / "standard" / level / name


def main():
    rows = []
    for subject, level in (("paper_subject1", "L2"), ("paper_subject2", "L1")):
        fit = paper_subject_fit(REPO / "data" / "control_points" / f"{subject}.csv",
                                read_points(standard(level, "landmarks.csv")), transfer="displacement")
        path = OUT / subject / f"{level}.csv"
        write_csv(path, {n: fit["final"][n] for n in CONTROL_POINTS})
        write_json({"level": level, "transfer": "displacement", "scale_mm_per_unit": fit["s"],
                    "rms_mm": fit["rms_mm"], "reflection_rms_mm": fit["reflection_rms_mm"],
                    "left_is_left": fit["left_is_left"], "names": "paper's names read through "
                    "vertebraflow.io.control_points.PAPER_NAMES (front = superior, back = inferior, left <-> right)"},
                   OUT / subject / "similarity.json")
        rows.append((subject, level, path))
        print(f"{subject} {level}: similarity scale {fit['s']:.3f} mm/unit, fit RMS {fit['rms_mm']:.1f} mm "
              f"(a reflection: {fit['reflection_rms_mm']:.1f} mm)")
    levels = ["L1", "L2", "L3", "L4", "L5"]
    final, truth = scoliosis_demo_final_points(
        {lv: read_points(standard(lv, "landmarks.csv")) for lv in levels}, cobb_deg=COBB_DEG,
        apex_rotation_deg=APEX_ROTATION_DEG, standard_surfaces={lv: read_ply(standard(lv, "mc.ply")) for lv in levels})
    for lv in levels:
        path = OUT / "scoliosis_demo" / f"{lv}.csv"
        write_csv(path, final[lv])
        rows.append(("scoliosis_demo", lv, path))
    write_json(truth, OUT / "scoliosis_demo" / "truth.json")
    print(f"scoliosis_demo: imposed frontal rotations {truth['imposed_cobb_deg']:g} deg apart, apex axial rotation "
          f"{APEX_ROTATION_DEG:g} deg; Cobb angle by definition {truth['cobb_deg']:.2f} deg "
          f"({truth['upper_level']}-{truth['lower_level']}, convex {truth['convex_side']})")
    sheet = REPO / "config" / "subjects.tsv"
    sheet.write_text("subject\tlevel\tcontrol_points\n" +
                     "".join(f"{s}\t{lv}\t{p.relative_to(REPO)}\n" for s, lv, p in rows))
    print(f"wrote {sheet}")
    json.dumps(truth)


if __name__ == "__main__":
    main()
