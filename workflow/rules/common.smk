# Config and sheet validation, wildcard constraints and input functions.
from pathlib import Path

from snakemake.utils import validate

from vertebraflow.sheets import load_vertebrae


validate(config, schema="../schemas/config.schema.yaml")

VERTEBRAE = load_vertebrae(config["vertebrae"], workflow.source_path("../schemas/vertebrae.schema.yaml"))
LEVELS = sorted(VERTEBRAE)

STD = "results/standard/{level}"


wildcard_constraints:
    level=r"[A-Za-z0-9][A-Za-z0-9_.-]*",


def vertebra(wildcards):
    return VERTEBRAE[wildcards.level]


def dicom_files(wildcards):
    """Every file of the level's DICOM folder, so adding or editing a slice reruns ingest."""
    folder = Path(vertebra(wildcards)["dicom"])
    return sorted(str(p) for p in folder.iterdir() if p.is_file())


def label_map(wildcards):
    row = vertebra(wildcards)
    return [row["label_map"]] if "label_map" in row else []


def all_outputs():
    per_level = [
        "volume.nii.gz", "geometry.json", "mask_binary.nii.gz", "mask_multilevel.nii.gz",
        "mask.nii.gz", "segmentation.tsv", "mc.ply", "cdt.vtu", "cdt_surface.ply", "decimated.ply",
    ]
    return expand(f"{STD}/{{name}}", level=LEVELS, name=per_level) + [
        "results/tables/mesh_comparison.tsv",
        "results/tables/segmentation.tsv",
    ]
