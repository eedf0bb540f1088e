"""Write the bundled example subjects' final control points and config/subjects.tsv.

Run after the standard models' landmarks exist (the Makefile target
``make example-subjects`` does both):

    make example-subjects   (the landmarks of L1-L5, then this script)

paper_subject1 (L2), paper_subject2 (L1)
    The paper's Tables 2 and 3 (data/control_points/paper_subject{1,2}.csv) give initial
    points on the paper's model and final points from stereo-radiography, in the paper's
    own frame (not mm of our CT). A similarity (Umeyama: scale, rotation, translation)
    maps the paper's initial points onto our detected landmarks of the level; the
    subject's *displacements* (final - initial) are carried through its scale and
    rotation and added to our landmarks (``transfer="displacement"``). Carrying the
    final *positions* instead would impose the paper's landmark layout (pedicle points
    ~75 units apart, ours ~20 mm) on our vertebra and squash it to ~0.65 of its volume;
    the similarity fit's RMS (13-14 mm) says how differently the two sets are placed.
scoliosis_demo (L1-L5)
    Each level's own landmarks moved rigidly onto a lumbar curve with a known frontal
    Cobb angle (25 deg between L1 and L5, convex to the left), after removing the
    level's natural frontal tilt, so the measured Cobb angle can be checked against the
    truth (written beside the points as truth.json).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from vertebraflow.io import write_json  # noqa: E402
from vertebraflow.landmarks_io import read_points, write_csv  # noqa: E402
from vertebraflow.subjects import paper_subject_fit, scoliosis_demo_final_points  # noqa: E402

OUT = REPO / "data" / "subjects"
COBB_DEG = 25.0


def landmarks(level):
    return read_points(REPO / "results" / "standard" / level / "landmarks.csv")


def main():
    rows = []
    for subject, level in (("paper_subject1", "L2"), ("paper_subject2", "L1")):
        fit = paper_subject_fit(REPO / "data" / "control_points" / f"{subject}.csv", landmarks(level),
                                transfer="displacement")
        path = OUT / subject / f"{level}.csv"
        write_csv(path, fit["final"])
        write_json({"level": level, "transfer": "displacement", "scale": fit["s"], "rms_mm": fit["rms_mm"],
                    "left_is_left": fit["left_is_left"]}, OUT / subject / "similarity.json")
        rows.append((subject, level, path))
        print(f"{subject} {level}: similarity scale {fit['s']:.3f}, fit RMS {fit['rms_mm']:.1f} mm")
    levels = ["L1", "L2", "L3", "L4", "L5"]
    final, truth = scoliosis_demo_final_points({lv: landmarks(lv) for lv in levels}, cobb_deg=COBB_DEG)
    for lv in levels:
        path = OUT / "scoliosis_demo" / f"{lv}.csv"
        write_csv(path, final[lv])
        rows.append(("scoliosis_demo", lv, path))
    write_json(truth, OUT / "scoliosis_demo" / "truth.json")
    print(f"scoliosis_demo: imposed Cobb {truth['cobb_deg']} deg")
    sheet = REPO / "config" / "subjects.tsv"
    sheet.write_text("subject\tlevel\tcontrol_points\n" +
                     "".join(f"{s}\t{lv}\t{p.relative_to(REPO)}\n" for s, lv, p in rows))
    print(f"wrote {sheet}")


if __name__ == "__main__":
    main()
