"""A batch's per-subject files (``cohort.outputs`` beyond the tables), from its in-memory results.

At cohort scale a subject's own jobs (``personalise``, ``fe_subject``, ``viewer_subject``)
would each pay start-up, imports and the standard models again and compute the subject a
second time. A batch job instead writes each subject's chosen files right after computing
its table rows, with the functions and the arrays those jobs use, so the files are byte for
byte theirs. A subject that fails has none of its files (what an earlier run wrote for it is
removed first), and the batch's manifest lists every file written with its size.
"""
from __future__ import annotations

import logging
import shutil
from pathlib import Path

from vertebraflow import io
from vertebraflow.fe.material import read_material_vtu
from vertebraflow.stages.export import write_subject_fe, write_subject_viewer
from vertebraflow.stages.personalise import DEFORMATION_COLUMNS, plausibility_summary, stack_spine, write_vertebrae
from vertebraflow.stages.subject_files import KINDS, subject_paths

log = logging.getLogger("vertebraflow")

MANIFEST_COLUMNS = ["subject", "path", "bytes"]


class SubjectFiles:
    """Writes the chosen files of each subject of a batch; the standard materials are read once."""

    def __init__(self, root, kinds, formats, standard_materials=None, material=None):
        unknown = set(kinds) - set(KINDS)
        if unknown:
            raise ValueError(f"unknown per-subject outputs {sorted(unknown)}; expected some of {list(KINDS)}")
        if "fe" in kinds and (not standard_materials or material is None):
            raise ValueError("the fe output needs each level's standard material.vtu (standard_materials) "
                             "and the material config (material)")
        self.root, self.kinds, self.formats = Path(root), tuple(kinds), tuple(formats)
        self.standard_materials, self.material = dict(standard_materials or {}), material
        self._materials = {}
        self.written = []  # manifest rows

    def paths(self, subject):
        return subject_paths(self.root, subject, self.kinds, self.formats)

    def clear(self, subject):
        """Remove what an earlier run wrote for ``subject`` (a subject that now fails keeps nothing)."""
        for path in self.paths(subject).values():
            if path.is_dir():
                shutil.rmtree(path)
            elif path.exists():
                path.unlink()

    def write(self, subject, moved, rows, points, finals, measured):
        """``subject``'s files from its in-memory result (:func:`~vertebraflow.personalisation.personalise.personalise_vertebrae`'s
        ``moved``, ``rows``, ``points`` in spine order, its ``measured`` indices) and its
        ``finals`` (every control point read, as the FE regions and the viewer read them)."""
        p = self.paths(subject)
        if "vertebrae" in p:
            write_vertebrae(p["vertebrae"], moved)
            io.write_rows_tsv([rows[lv] for lv in rows], DEFORMATION_COLUMNS, p["deformation"])
        if "indices" in p:
            stack_spine(subject, {lv: m["surface"] for lv, m in moved.items()},
                        {lv: m["decimated"] for lv, m in moved.items()}, points, vtm=p.get("vtm"),
                        ply=p.get("ply"), png=p.get("png"), indices=p["indices"],
                        plausibility=plausibility_summary(rows), measured=measured)
        if "fe" in self.kinds:
            self._write_fe(subject, moved, finals, p)
        if "viewer" in p:
            write_subject_viewer(subject, {lv: m["surface"] for lv, m in moved.items()}, finals, p["viewer"])
        for path in p.values():
            files = sorted(f for f in path.rglob("*") if f.is_file()) if path.is_dir() else [path]
            self.written += [{"subject": subject, "path": str(f), "bytes": f.stat().st_size} for f in files]

    def _write_fe(self, subject, moved, finals, p):
        finals = {lv: finals[lv] for lv in moved}
        for lv in moved:
            if lv not in self._materials:
                self._materials[lv] = read_material_vtu(self.standard_materials[lv])
        write_subject_fe(subject, {lv: m["tets"] for lv, m in moved.items()},
                         {lv: self._materials[lv] for lv in moved}, finals,
                         inp=p.get("inp"), msh=p.get("msh"), feb=p.get("feb"), materials=p["materials"],
                         material=self.material, axes=p["axes"],
                         sources={lv: (f"{subject} {lv} (in memory)", self.standard_materials[lv]) for lv in moved})

    def write_manifest(self, path):
        """The batch's manifest: one row per file written (subject, path, bytes)."""
        io.write_rows_tsv(self.written, MANIFEST_COLUMNS, path)
        log.info("batch files: %d files, %.1f MB for %d subjects", len(self.written),
                 sum(r["bytes"] for r in self.written) / 1e6, len({r["subject"] for r in self.written}))
