# Config and sheet validation, wildcard constraints and input functions.
import re
from pathlib import Path

from snakemake.utils import validate

from vertebraflow.workflow.config import coerce_config
from vertebraflow.io.dicom_checks import ingest_memory_mb
from vertebraflow.workflow.failures import summarise_failures
from vertebraflow.workflow.sheets import load_subjects, load_vertebrae
from vertebraflow.io.points_table import is_points_table, load_points_table
from vertebraflow.radiography.sheet import load_radiographs, radiograph_subjects, row_inputs
from vertebraflow.workflow import cohort
from vertebraflow.stages.subject_files import subject_paths


# --config key={a: true} arrives as strings and YAML 1.1 reads 1e9 as a string: coerce
# to the schema's types (and refuse NaN/inf) before validating.
coerce_config(config, workflow.source_path("../schemas/config.schema.yaml"))
validate(config, schema="../schemas/config.schema.yaml")

VERTEBRAE = load_vertebrae(config["vertebrae"], workflow.source_path("../schemas/vertebrae.schema.yaml"))
LEVELS = sorted(VERTEBRAE)
# Subjects: {subject: {level: control points source}} in sheet order. A points table
# names itself as every level's source (vertebraflow.io.points_table). Only the main
# process validates: a cluster job re-reads the sheet unchecked (docs/cohorts.md).
POINTS_TABLE = is_points_table(config["subjects"])
POINT_DIGESTS = {}
if POINTS_TABLE:
    SUBJECTS, POINT_DIGESTS = load_points_table(config["subjects"], LEVELS, validate=workflow.is_main_process)
elif workflow.is_main_process:
    SUBJECTS = load_subjects(
        config["subjects"], workflow.source_path("../schemas/subjects.schema.yaml"), set(LEVELS)
    )
else:
    SUBJECTS = cohort.subject_sheet_unchecked(config["subjects"])
# Subjects given by their radiographs: their control points are reconstructed
# (workflow/rules/radiographs.smk), then they are subjects like any other (before anything uses SUBJECTS).
RADIOGRAPHS = (
    load_radiographs(config["radiographs"], workflow.source_path("../schemas/radiographs.schema.yaml"), set(LEVELS))
    if config["radiographs"] else {}
)
SUBJECTS.update(radiograph_subjects(RADIOGRAPHS, SUBJECTS, config["subjects"], config["radiographs"]))
BATCHES = cohort.batches(SUBJECTS, config["cohort"]["batch_size"])
OUTPUTS = config["cohort"]["outputs"]
FE_FORMATS = config["fe"]["formats"]
BATCH = "results/cohort/batches/{batch}"
# Small cohorts: each subject's heavy outputs from its own jobs (declared files, report entries); larger
# ones: each batch writes its subjects' files (vertebraflow.stages.batch_files), listed in its manifest.
BATCH_FILES = cohort.batch_files(OUTPUTS, len(SUBJECTS), config["cohort"]["subject_jobs_up_to"],
                                 config["spine"]["discs"])
BATCH_OF = {s: b for b, members in BATCHES.items() for s in members}
# per-subject files shown in the report only for small cohorts (the cohort page covers the rest)
REPORT_SUBJECTS = len(SUBJECTS) <= config["cohort"]["subject_jobs_up_to"]
# a run with nothing to do calls no hook: failed.tsv must not keep subjects since removed
if workflow.is_main_process and not workflow.dryrun:
    cohort.prune_failed("results/failed.tsv", SUBJECTS, LEVELS)


def subject_report(path, **kwargs):
    """``report(path, ...)`` for small cohorts, else the bare path (no per-subject report entry)."""
    return report(path, **kwargs) if REPORT_SUBJECTS else path

STD = "results/standard/{level}"
SUBJ = "results/subjects/{subject}"


wildcard_constraints:
    level="|".join(re.escape(level) for level in LEVELS),
    subject=r"[A-Za-z0-9][A-Za-z0-9_.-]*",


def vertebra(wildcards):
    return VERTEBRAE[wildcards.level]


def sheet_value(column):
    """Param function: the level's value in the vertebrae sheet's ``column`` (None when empty)."""
    return lambda wildcards: vertebra(wildcards).get(column)


def dicom_files(wildcards):
    """Every file of the level's DICOM folder, so adding or editing a slice reruns ingest."""
    folder = Path(vertebra(wildcards)["dicom"])
    return sorted(str(p) for p in folder.iterdir() if p.is_file())


def ingest_mem_mb(wildcards, input):
    """The ingest job's memory grows with its series (vertebraflow.io.dicom_checks.ingest_memory_mb)."""
    return ingest_memory_mb(input.size_mb)


def label_map(wildcards):
    row = vertebra(wildcards)
    return [row["label_map"]] if "label_map" in row else []


def shape_prior_files(wildcards):
    """The shape prior's reference files (config segmentation.prior) for a crop-box or whole-scan row, so a
    change to them reruns segment; none for label-mode rows or when the prior is off."""
    prior = config["segmentation"]["prior"]
    if "label_map" in vertebra(wildcards) or prior["use"] == "never":
        return []
    ct = Path(prior["ct"])
    files = sorted(str(p) for p in ct.iterdir() if p.is_file()) if ct.is_dir() else [str(ct)]
    return files + [prior["label_map"], prior["labels"]]


def landmark_override(wildcards):
    row = vertebra(wildcards)
    return [row["landmarks"]] if "landmarks" in row else []


def scan_of(level):
    """Which scan a level comes from (levels of one scan are compared in the accuracy table)."""
    row = VERTEBRAE[level]
    return f"{row['dicom']}|{row.get('series_uid', '')}"


def subject_levels(wildcards):
    return sorted(SUBJECTS[wildcards.subject])


def points_inputs(sources):
    """Input files for control-point sources: point files as they are, the points table
    once and ``ancient`` (appending to it must not rerun every job: the points' digest
    param is the trigger)."""
    files = list(dict.fromkeys(sources))
    return [ancient(f) if POINTS_TABLE and f == config["subjects"] else f for f in files]


def subject_points(wildcards):
    return points_inputs(SUBJECTS[wildcards.subject][lv] for lv in subject_levels(wildcards))


def subject_sources(wildcards):
    """{level: points source} of the subject (a file, or the points table)."""
    return {lv: SUBJECTS[wildcards.subject][lv] for lv in subject_levels(wildcards)}


def subject_digest(wildcards):
    return POINT_DIGESTS.get(wildcards.subject, "")


def subject_standard(name):
    """Input function: the standard file ``name`` (e.g. mc.ply) of each of the subject's levels."""
    return lambda wildcards: expand(f"{STD}/{name}", level=subject_levels(wildcards))


def batch_standard(name):
    """Input function: the standard file ``name`` of each level the batch's subjects use."""
    return lambda wildcards: expand(f"{STD}/{name}", level=batch_levels(wildcards))


def batch_levels(wildcards):
    return sorted({lv for s in BATCHES[wildcards.batch] for lv in SUBJECTS[s]})


def batch_points(wildcards):
    return points_inputs(SUBJECTS[s][lv] for s in BATCHES[wildcards.batch] for lv in sorted(SUBJECTS[s]))


def batch_subjects(wildcards):
    """The batch's subjects in sheet order, each {level: points source}: its membership is a param,
    so adding a subject to the last batch reruns it."""
    return {s: {lv: SUBJECTS[s][lv] for lv in sorted(SUBJECTS[s])} for s in BATCHES[wildcards.batch]}


def batch_digest(wildcards):
    return [POINT_DIGESTS.get(s, "") for s in BATCHES[wildcards.batch]] if POINTS_TABLE else []


def batch_materials(wildcards):
    """The standard materials a batch's FE files need (when its batch writes them)."""
    return expand(f"{STD}/material.vtu", level=batch_levels(wildcards)) if "fe" in BATCH_FILES else []


def batch_files_params():
    """The batch rule's params for the files it writes (none when it writes none: tables-only
    batches keep their params, so switching cohort.outputs back and forth does not rerun them)."""
    if not BATCH_FILES:
        return {}
    return {"files": list(BATCH_FILES), "formats": FE_FORMATS, "material": config["material"]}


def batch_runtime(wildcards):
    return cohort.batch_runtime_minutes(len(BATCHES[wildcards.batch]), bool(BATCH_FILES))


def subject_folder(wildcards):
    return f"results/subjects/{wildcards.subject}/vertebrae"


def vertebrae_input(own=None):
    """Input function for a subject's vertebrae folder. When its batch writes the meshes, the
    folder is no declared output: the input is the batch's manifest instead (the job runs
    after the batch, and again after the batch reruns), unless the job's own output
    (``own``: fe, viewer) is written by the batch too; that job only runs when asked for
    by target, from the subject's own ``personalise`` job."""
    def vertebrae(wildcards):
        if "meshes" in BATCH_FILES and own not in BATCH_FILES:
            return f"results/cohort/batches/{BATCH_OF[wildcards.subject]}/files.tsv"
        return subject_folder(wildcards)
    return vertebrae


def batch_status_tables():
    return {b: f"results/cohort/batches/{b}/status.tsv" for b in BATCHES}


def subject_discs(wildcards):
    """The subject's discs folder when spine.discs is on (an input of its FE model and viewer)."""
    return [f"results/subjects/{wildcards.subject}/discs"] if config["spine"]["discs"] else []


def subject_outputs():
    """The per-subject files cohort.outputs asks for (tables come from the batches), less those
    the batches write (their manifests stand for them)."""
    chosen = [o for o in OUTPUTS if o not in BATCH_FILES]  # vertebraflow.stages.subject_files names them
    discs = ["discs", "discs.tsv", "discs.png"] if config["spine"]["discs"] and cohort.heavy_outputs(OUTPUTS) else []
    manifests = expand(f"{BATCH}/files.tsv", batch=sorted(BATCHES)) if BATCH_FILES else []
    return manifests + [
        str(path) for s in sorted(SUBJECTS)
        for path in [*subject_paths("results/subjects", s, chosen, FE_FORMATS).values(),
                     *(Path("results/subjects") / s / name for name in discs)]
    ]


def all_outputs():
    per_level = [
        "volume.nii.gz", "geometry.json", "mask_binary.nii.gz", "mask_multilevel.nii.gz",
        "mask.nii.gz", "segmentation.tsv", "mc.ply", "cdt.vtu", "cdt_surface.ply", "decimated.ply",
        "landmarks.csv", "landmarks.mrk.json", "models.png",
    ]
    return (
        expand(f"{STD}/{{name}}", level=LEVELS, name=per_level)
        + expand(f"{STD}/{{name}}", level=LEVELS, name=["material.vtu", "fe/materials.tsv", "viewer.html"])
        + expand(f"{STD}/fe/{{level}}.{{ext}}", level=LEVELS, ext=FE_FORMATS)
        + subject_outputs()
        + [
            "results/tables/mesh_comparison.tsv",
            "results/tables/segmentation.tsv",
            "results/tables/deformation.tsv",
            "results/tables/indices.tsv",
            "results/tables/subjects.tsv",
            "results/tables/cohort.png",
            "results/tables/flagged.tsv",
            "results/tables/personalisation_accuracy.tsv",
            "results/tables/personalisation_accuracy.png",
            "results/tables/virtual_test.tsv",  # workflow/rules/virtual_test.smk
        ]
        + expand(f"{STD}/fe/strain.png", level=LEVELS)
        + (expand("results/subjects/{subject}/virtual_test.tsv", subject=sorted(SUBJECTS))
           if config["virtual_test"]["subjects"] else [])
    )


# Radiograph subjects (workflow/rules/radiographs.smk)
RAD = SUBJ  # a radiograph subject's files are a subject's
RADIOGRAPH_SUBJECT = "|".join(re.escape(s) for s in sorted(RADIOGRAPHS)) or "(?!)"


def radiograph_levels(wildcards):
    return RADIOGRAPHS[wildcards.subject]["levels"]


def radiograph_row(wildcards):
    """The subject's row of the radiograph sheet (less its row number)."""
    return {k: v for k, v in RADIOGRAPHS[wildcards.subject].items() if k != "_row"}


def radiograph_standard(name):
    """Input function: the standard file ``name`` of each level of the radiograph subject."""
    return lambda wildcards: expand(f"{STD}/{name}", level=radiograph_levels(wildcards))


def radiograph_images(wildcards):
    row = RADIOGRAPHS[wildcards.subject]
    return [row[k] for k in ("frontal", "lateral") if k in row]


def radiograph_outputs():
    """The reconstructions, and the overlay picture where the subjects' pictures are asked for
    (cohort.outputs `picture`: it draws the personalised vertebrae)."""
    names = ["reconstruction.tsv", "reconstruction.json"] + (["radiographs.png"] if "picture" in OUTPUTS else [])
    return expand(f"{RAD}/{{name}}", subject=sorted(RADIOGRAPHS), name=names)
