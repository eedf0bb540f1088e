"""The cohort tables, assembled from the columns each stage declares beside its algorithm.

A stage's sidecar JSON (``mc.json``, ``cdt.json`` ...) holds its summary; the stage's
module declares which of its keys are cohort-table columns (``TABLE_FIELDS``; the
paper's Table 1 columns apart, ``TABLE1_FIELDS``, so they come first), so a new summary
column is added in one place, next to the code that computes it.
"""
from __future__ import annotations

import pandas as pd

from vertebraflow import io
from vertebraflow.io import dicom
from vertebraflow.meshing import cdt, decimate, marching_cubes
from vertebraflow.segmentation import vertebra
from vertebraflow.segmentation.quality import quality_text
from vertebraflow.stages.mesh import COMPARISON_FIELDS


def mesh_table():
    """``mesh_comparison.tsv``, (sidecar, its fields) in column order: the paper's Table 1, then the checks."""
    return (("geometry", dicom.TABLE_FIELDS), ("mc", marching_cubes.TABLE1_FIELDS), ("cdt", cdt.TABLE1_FIELDS),
            ("mc", marching_cubes.TABLE_FIELDS), ("cdt", cdt.TABLE_FIELDS), ("comparison", COMPARISON_FIELDS),
            ("decimated", decimate.TABLE_FIELDS))


def segmentation_table():
    """``segmentation.tsv``: one row per vertebra."""
    return (("segmentation", vertebra.TABLE_FIELDS),)


def _cell(value):
    return " ".join(f"{v:g}" for v in value) if isinstance(value, list) else value


def table_rows(levels, sidecars, layout, quality_from):
    """One row per level: ``level``, the declared fields of each sidecar, ``quality``.

    ``sidecars`` maps a sidecar name to its files (one per level, in ``levels`` order);
    ``quality`` joins the ``quality_flags`` of the sidecars named in ``quality_from`` (a list).
    """
    rows = []
    for i, level in enumerate(levels):
        loaded = {name: io.read_json(sidecars[name][i]) for name in dict.fromkeys([n for n, _ in layout] + quality_from)}
        row = {"level": level}
        for name, fields in layout:
            for column, key, *default in fields:
                row[column] = _cell(loaded[name].get(key, *default) if default else loaded[name][key])
        row["quality"] = quality_text([f for name in quality_from for f in loaded[name].get("quality_flags", [])])
        rows.append(row)
    return rows


def tables(levels, sidecars, mesh_comparison, segmentation):
    """Cohort tables: ``mesh_comparison`` (Table 1 + checks) and ``segmentation`` (TSV paths).

    ``sidecars`` maps ``geometry``, ``segmentation``, ``mc``, ``cdt``, ``decimated`` and
    ``comparison`` to their JSON files, one per level.
    """
    io.write_tsv(pd.DataFrame(table_rows(levels, sidecars, mesh_table(), ["segmentation", "mc"])), mesh_comparison)
    io.write_tsv(pd.DataFrame(table_rows(levels, sidecars, segmentation_table(), ["segmentation"])), segmentation)
