"""The cohort page of the report: distributions over the subjects, and who failed or was flagged.

One figure whatever the cohort's size (histograms and box plots, never a picture per
subject), and one table listing only the subjects that failed or carry a warning.
"""
from __future__ import annotations

import re

import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from vertebraflow import io
from vertebraflow.anatomy import sorted_levels

#: warning kinds counted in the figure (the texts of guards.warnings_for)
KINDS = {"principal stretch": r"principal stretch", "volume ratio": r"volume ratio",
         "inverted tets": r"inverted tet", "interpenetration": r"interpenetrates"}
FLAGGED_COLUMNS = ["subject", "status", "levels", "problem"]


def cohort_figure(indices, deformation, png):
    """Histograms of Cobb angle and lordosis, axial rotation per level, warning counts (``png``)."""
    ind = pd.read_csv(indices, sep="\t")
    rows = pd.read_csv(deformation, sep="\t", keep_default_na=False)
    fig = Figure(figsize=(11, 7.5))
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2)
    for ax, column, label in ((axes[0, 0], "cobb_deg", "Cobb angle (deg)"),
                              (axes[0, 1], "lordosis_deg", "lordosis (deg)")):
        values = ind[column].dropna() if column in ind else []
        ax.hist(values, bins=30, color="#4c72b0")
        ax.set_xlabel(label)
        ax.set_ylabel("subjects")
        ax.set_title(f"{label}: {len(values)} subjects" + (f", median {values.median():.1f}" if len(values) else ""))
    rot = {c[len("axial_rotation_"):-len("_deg")]: c for c in ind.columns if c.startswith("axial_rotation_")}
    levels = sorted_levels(rot)
    data = [ind[rot[lv]].dropna().to_numpy() for lv in levels]
    if levels:
        axes[1, 0].boxplot(data, tick_labels=levels, showfliers=len(ind) <= 1000)
    axes[1, 0].set_ylabel("axial rotation (deg, + = to the patient's left)")
    axes[1, 0].set_title("axial rotation per level")
    warnings = rows["warnings"] if "warnings" in rows else pd.Series([], dtype=str)
    counts = [int(warnings.str.contains(p, regex=True).sum()) for p in KINDS.values()]
    axes[1, 1].barh(list(KINDS), counts, color="#dd8452")
    axes[1, 1].set_xlabel(f"vertebrae flagged (of {len(rows)})")
    axes[1, 1].set_title("deformation warnings")
    fig.suptitle(f"Cohort: {len(ind)} personalised subjects, {len(rows)} vertebrae")
    fig.tight_layout()
    with io.atomic_output(png) as tmp:
        fig.savefig(tmp, format="png", dpi=90)


def flagged_table(status, indices, out):
    """The subjects that failed (with the reason) or carry a warning (with the warnings)."""
    st = pd.read_csv(status, sep="\t", keep_default_na=False, dtype={"subject": str})
    ind = pd.read_csv(indices, sep="\t", keep_default_na=False, dtype={"subject": str})
    failed = st[st["status"] == "failed"].assign(problem=lambda t: t["reason"])
    warned = ind[ind["warnings"] != ""].assign(status="flagged", problem=lambda t: t["warnings"])
    table = pd.concat([failed.reindex(columns=FLAGGED_COLUMNS), warned.reindex(columns=FLAGGED_COLUMNS)],
                      ignore_index=True)
    table["problem"] = table["problem"].map(lambda t: re.sub(r"\s+", " ", str(t)))
    io.write_tsv(table, out)
