"""The cohort stages: a batch of subjects personalised in one job, and the cohort tables.

A batch pays Python start-up, imports and the reading of each standard level once for
all its subjects. A subject that fails (degenerate or implausible points, a kriging
error) is recorded in the batch's status table with its reason; the others go on, and
the job succeeds. Each subject's rows are computed by the functions a subject alone
uses (:func:`vertebraflow.personalisation.personalise.personalise_vertebrae`), so they are the same.
"""
from __future__ import annotations

import logging
import time

import pandas as pd

from vertebraflow import io
from vertebraflow.io.points_table import read_subject_points
from vertebraflow.personalisation.indices import spine_indices
from vertebraflow.personalisation.personalise import personalise_vertebrae
from vertebraflow.anatomy import sorted_levels
from vertebraflow.stages.personalise import (COHORT_DEFORMATION_COLUMNS, DEFORMATION_COLUMNS, plausibility_summary,
                                             read_standards)

log = logging.getLogger("vertebraflow")

STEPS = ("kriging", "checks", "interpenetration", "indices", "writing")
STATUS_COLUMNS = ["subject", "status", "levels", "reason"] + [f"{s}_seconds" for s in STEPS]
INDEX_COLUMNS = ["subject", "levels", "cobb_deg", "cobb_upper_level", "cobb_lower_level", "cobb_convex_side",
                 "lordosis_deg", "kyphosis_deg"]


def indices_row(subject, measured, rows):
    """One row of ``results/tables/indices.tsv`` from a subject's indices and deformation rows."""
    levels = sorted_levels(measured["per_level"])
    out = {"subject": subject, "levels": ",".join(levels),
           "cobb_deg": measured["cobb"]["angle_deg"], "cobb_upper_level": measured["cobb"]["upper_level"],
           "cobb_lower_level": measured["cobb"]["lower_level"], "cobb_convex_side": measured["cobb"]["convex_side"],
           "lordosis_deg": measured["lordosis"]["angle_deg"], "kyphosis_deg": measured["kyphosis"]["angle_deg"]}
    for level in levels:
        out[f"axial_rotation_{level}_deg"] = measured["axial_rotation_deg"][level]
    out["warnings"] = "; ".join(f"{lv}: {rows[lv]['warnings']}" for lv in levels if rows[lv]["warnings"])
    return out


def index_columns(rows):
    """The indices table's columns: fixed ones, each level's axial rotation (spine order), warnings."""
    levels = sorted_levels({k[len("axial_rotation_"):-len("_deg")] for r in rows for k in r
                            if k.startswith("axial_rotation_")})
    return INDEX_COLUMNS + [f"axial_rotation_{lv}_deg" for lv in levels] + ["warnings"]


def personalise_one(subject, levels, standards, finals, kriging, result=None):
    """A subject's deformation rows and indices row, with CPU seconds by step; ``result``
    (a dict, optional) receives the in-memory ``moved``, ``points`` and ``measured``; ``kriging``
    is config ``kriging``."""
    timer = {}
    moved, rows, points = personalise_vertebrae(subject, levels, standards, finals, timer=timer, **kriging)
    cpu = time.process_time()
    measured = spine_indices(points, {lv: m["surface"] for lv, m in moved.items()})
    measured["plausibility"] = plausibility_summary(rows)
    timer["indices"] = time.process_time() - cpu
    if result is not None:
        result |= {"moved": moved, "points": points, "measured": measured}
    return rows, indices_row(subject, measured, rows), timer


def personalise_batch(subjects, standard_paths, *, status, deformation, indices, drift, kernel, nugget, prealign,
                      files=None, manifest=None):
    """Personalise the ``subjects`` (``{subject: {level: points source}}``, in order) in one job.

    ``standard_paths`` maps each level used to its standard files (as
    :func:`~vertebraflow.stages.personalise.personalise_subject`; ``drift`` ... ``prealign``:
    config ``kriging.*``). Writes the TSVs
    ``status`` (one row per subject: ``ok`` or ``failed`` with the reason, CPU seconds
    by step), ``deformation`` (the subjects' rows of the deformation table) and
    ``indices`` (one row per subject). With ``files`` (a
    :class:`~vertebraflow.stages.batch_files.SubjectFiles`) each subject's chosen files
    too, from the same in-memory result, and their list to ``manifest``. Returns the status rows.
    """
    kriging = {"drift": drift, "kernel": kernel, "nugget": nugget, "prealign": prealign}
    standards = read_standards(sorted_levels({lv for lvs in subjects.values() for lv in lvs}), standard_paths)
    status_rows, deformation_rows, index_rows = [], [], []
    for subject, sources in subjects.items():
        levels = sorted_levels(sources)
        row = {"subject": subject, "status": "ok", "levels": ",".join(levels), "reason": ""}
        try:
            if files is not None:
                files.clear(subject)
            finals = {lv: read_subject_points(sources[lv], subject, lv) for lv in levels}
            result = {}
            rows, index_row, timer = personalise_one(subject, levels, standards, finals, kriging, result)
            if files is not None:
                cpu = time.process_time()
                files.write(subject, result["moved"], rows, result["points"], finals, result["measured"])
                timer["writing"] = time.process_time() - cpu
        except Exception as exc:  # noqa: BLE001 - one subject's failure is recorded, not raised
            reason = f"{type(exc).__name__}: {exc}".replace("\n", " ").replace("\t", " ")
            log.warning("subject %s failed (recorded in the status table): %s", subject, reason)
            if files is not None:
                files.clear(subject)  # none of a failed subject's files, not a part of them
            status_rows.append(row | {"status": "failed", "reason": reason})
            continue
        deformation_rows += [rows[lv] for lv in levels]
        index_rows.append(index_row)
        status_rows.append(row | {f"{s}_seconds": timer.get(s, 0.0) for s in STEPS})
    t0 = time.perf_counter()
    io.write_rows_tsv(deformation_rows, DEFORMATION_COLUMNS, deformation)
    io.write_rows_tsv(index_rows, index_columns(index_rows), indices)
    io.write_rows_tsv(status_rows, STATUS_COLUMNS, status)
    if files is not None:
        files.write_manifest(manifest)
    failed = sum(r["status"] == "failed" for r in status_rows)
    log.info("batch of %d subjects: %d failed; tables written in %.3f s", len(status_rows), failed,
             time.perf_counter() - t0)
    return status_rows


def cohort_tables(status_tables, deformation_tables, indices_tables, *, status, deformation, indices):
    """The cohort's tables from its batches': status, deformation (timings dropped) and indices.

    Rows are in subject order (as the per-subject tables were joined), whatever the batches.
    """
    def joined(paths, columns):
        frames = [io.read_tsv(p, columns, dtype={"subject": str}, keep_default_na=False, na_values=[""])
                  for p in paths]
        frames = [f for f in frames if len(f)]
        table = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)
        return table.sort_values("subject", kind="stable", ignore_index=True)

    # writing_seconds: absent from the status tables of batches that wrote no files before it was kept
    required = [c for c in STATUS_COLUMNS if c != "writing_seconds"]
    io.write_tsv(joined(status_tables, required).reindex(columns=STATUS_COLUMNS), status)
    io.write_tsv(joined(deformation_tables, DEFORMATION_COLUMNS)[COHORT_DEFORMATION_COLUMNS], deformation)
    table = joined(indices_tables, INDEX_COLUMNS + ["warnings"])
    columns = index_columns([{c: None for c in table.columns}])
    io.write_tsv(table.reindex(columns=columns), indices)
