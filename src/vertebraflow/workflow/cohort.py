"""Cohort bookkeeping for the Snakefile: batches of subjects, chosen outputs, quick sheet reading.

Batch membership must be the same in every process that parses the Snakefile (the main
one and each cluster job), and appending subjects to the sheet must leave the earlier
batches as they are: batches are fixed-size blocks of the subjects in sheet order
(order of first appearance), named ``b0000``, ``b0001``, ...
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

from vertebraflow.io import atomic_output

#: the per-subject outputs ``cohort.outputs`` chooses from
OUTPUTS = ("tables", "meshes", "spine", "picture", "fe", "viewer")
#: outputs that need the subject's own ``personalise`` job (meshes, spine and picture come together)
HEAVY = ("meshes", "spine", "picture", "fe", "viewer")


def batches(subjects, size):
    """``{batch id: [subject, ...]}``: blocks of ``size`` subjects in the mapping's order."""
    names = list(subjects)
    return {f"b{i // size:04d}": names[i:i + size] for i in range(0, len(names), size)}


def subject_sheet_unchecked(path):
    """``{subject: {level: control_points}}`` of a per-file subject sheet, without validation.

    For cluster job processes: their main process validated the sheet already, and a
    job must not redo 10,000 subjects' file checks when it parses the Snakefile.
    """
    subjects = {}
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh, delimiter="\t"):
            subject, level = (row.get("subject") or "").strip(), (row.get("level") or "").strip()
            if subject and level:
                subjects.setdefault(subject, {})[level] = (row.get("control_points") or "").strip()
    return subjects


def batch_files(outputs, n_subjects, subject_jobs_up_to, discs):
    """The heavy outputs the batches write for their subjects (a tuple, in :data:`HEAVY` order).

    Empty for cohorts of at most ``subject_jobs_up_to`` subjects: each subject has its own
    jobs then, every file a declared output (and the report's per-subject entries). With
    ``discs`` (config ``spine.discs``) the FE model and the viewer hold the discs, so they stay per-subject jobs.
    """
    if n_subjects <= subject_jobs_up_to:
        return ()
    chosen = [o for o in HEAVY if o in outputs]
    return tuple(o for o in chosen if not (discs and o in ("fe", "viewer")))


def batch_runtime_minutes(n_subjects, writes_files):
    """A batch job's Slurm time limit: twice the seconds per subject measured on a loaded
    2-core node (about 3 s for the tables, 20 s with every file), at least an hour."""
    seconds = 20.0 if writes_files else 3.0
    return max(60, math.ceil(2 * n_subjects * seconds / 60))


def batch_mem_mb(writes_files):
    """A batch job's memory (MB): a subject's FE model is assembled in memory when it writes files."""
    return 3000 if writes_files else 2000


def heavy_outputs(outputs):
    """True when ``cohort.outputs`` asks for any output beyond the tables."""
    return any(o in HEAVY for o in outputs)


def prune_failed(path, subjects, levels):
    """Drop the rows of ``failed.tsv`` whose subject or level is no longer in the sheets.

    A run with nothing to do calls no hook, so the table would otherwise keep rows of
    subjects since removed from the sheet. Written atomically; a missing file is left so.
    """
    path = Path(path)
    if not path.is_file():
        return
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh, delimiter="\t"))
        columns = list(rows[0]) if rows else None
    if not rows:
        return
    known = set(subjects) | set(levels)
    keep = [r for r in rows if _item_known(r, known)]
    if len(keep) == len(rows):
        return
    with atomic_output(path) as tmp:
        with open(tmp, "w", newline="") as fh:
            writer = csv.DictWriter(fh, columns, delimiter="\t", lineterminator="\n")
            writer.writeheader()
            writer.writerows(keep)


def _item_known(row, known):
    """A failed.tsv row's item is still in the sheets (tables, batches and rules without an item are kept)."""
    item, rule = row.get("item", ""), row.get("rule", "")
    per_item = rule not in ("tables", "deformation_table", "cohort_tables", "personalisation_accuracy") \
        and not (rule == "personalise_batch" and item.startswith("b") and item[1:].isdigit())
    return not per_item or item in known
