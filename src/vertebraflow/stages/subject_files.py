"""Where each per-subject output of ``cohort.outputs`` lives: one mapping for the rules' targets
(``workflow/rules/common.smk``) and for the batches that write the files themselves
(:mod:`vertebraflow.stages.batch_files`)."""
from __future__ import annotations

from pathlib import Path

#: what a batch can write for each subject (``cohort.outputs`` less ``tables``)
KINDS = ("meshes", "spine", "picture", "fe", "viewer")


def subject_paths(root, subject, kinds, formats):
    """``{name: path}`` of the files ``kinds`` (some of :data:`KINDS`) give a subject under
    ``root/subject``, as the per-subject rules name them (``vertebrae`` and ``spine_pieces``
    are folders); ``formats`` is config ``fe.formats``."""
    d = Path(root) / subject
    paths = {}
    if "meshes" in kinds:
        paths |= {"vertebrae": d / "vertebrae", "deformation": d / "deformation.tsv"}
    if "spine" in kinds:
        paths |= {"vtm": d / "spine.vtm", "spine_pieces": d / "spine", "ply": d / "spine.ply"}
    if "picture" in kinds:
        paths["png"] = d / "spine.png"
    if {"meshes", "spine", "picture"} & set(kinds):
        paths["indices"] = d / "indices.json"
    if "fe" in kinds:
        paths |= {ext: d / "fe" / f"{subject}.{ext}" for ext in formats}
        paths |= {"axes": d / "fe" / f"{subject}_axes.json", "materials": d / "fe" / "materials.tsv"}
    if "viewer" in kinds:
        paths["viewer"] = d / "viewer.html"
    return paths
