"""Shared fixtures: paths of the bundled real CT and a one-time full workflow run."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from vertebraflow.workflow.config import fill_defaults, schema_defaults

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
LUMBAR_DICOM = DATA / "ct" / "lumbar_ct_dicom"
THORACIC_DICOM = DATA / "ct" / "thoracic_ct_dicom"
LUMBAR_LABELS = DATA / "ct" / "lumbar_ct_labels.nii.gz"
LUMBAR_LABEL = {"L1": 31, "L2": 30, "L3": 29, "L4": 28, "L5": 27}

# tools/ holds generators the tests check and use (example_subjects), not pipeline code
sys.path.insert(0, str(REPO / "tools"))


def copy_slices(src, dst, names=None):
    """Copy a series' files (or only ``names``) into ``dst``, to break the copy, not the original."""
    dst.mkdir(parents=True, exist_ok=True)
    for path in sorted(src.iterdir()) if names is None else [src / n for n in names]:
        shutil.copy(path, dst / path.name)
    return dst


def edit_dicom(path, **attrs):
    """Set DICOM attributes of one file in place (pydicom keywords)."""
    import pydicom

    ds = pydicom.dcmread(path)
    for name, value in attrs.items():
        setattr(ds, name, value)
    ds.save_as(path)


def snakemake(workdir, *args, check=True):
    """Run this repo's workflow in ``workdir`` (which holds config/ and data/)."""
    cmd = [str(Path(sys.executable).with_name("snakemake")), "-s", str(REPO / "Snakefile"),
           "--directory", str(workdir), "--cores", "2", *args]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=workdir)
    if check and res.returncode != 0:
        raise AssertionError(f"snakemake {' '.join(args)} failed:\n{res.stdout[-4000:]}\n{res.stderr[-8000:]}")
    return res


def make_workdir(path):
    """A fresh working directory with the bundled config and data (relative paths as in the repo)."""
    path.mkdir(parents=True, exist_ok=True)
    shutil.copytree(REPO / "config", path / "config", dirs_exist_ok=True)
    if not (path / "data").exists():
        os.symlink(DATA, path / "data")
    return path


@pytest.fixture(scope="module")
def labels():
    """The bundled lumbar CT's reference vertebra label map."""
    import SimpleITK as sitk

    return sitk.ReadImage(str(LUMBAR_LABELS))


@pytest.fixture(scope="module")
def ct():
    """The bundled lumbar CT as read by the workflow's ingest (HU, LPS)."""
    from vertebraflow.io.dicom import read_series

    return read_series(LUMBAR_DICOM, **INGEST)[0]


def prism_tets(n=24, r=10.0, h=20.0, offset=(0.0, 0.0, 0.0), max_volume=2.0):
    """Tets of a regular n-gon prism of circumradius ``r`` from z = 0 to ``h`` (moved by
    ``offset`` before meshing): a stand-in for a vertebral body with known area and height."""
    import numpy as np

    from vertebraflow.geometry.mesh import orient_outward
    from vertebraflow.meshing import tetmesh

    ang = np.arange(n) * 2 * np.pi / n
    ring = np.c_[r * np.cos(ang), r * np.sin(ang)]
    v = np.vstack([np.c_[ring, np.zeros(n)], np.c_[ring, np.full(n, h)], [[0, 0, 0], [0, 0, h]]])
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
    v = v + np.asarray(offset, dtype=float)
    return tetmesh.tetrahedralize(v, orient_outward(v, np.array(f)), quality=1.5, max_volume=max_volume)


def no_subjects(wd, keep_subjects=False):
    """Empty the bundled subject and radiograph sheets of a work directory (for runs on a
    smaller vertebrae sheet: the bundled subjects use L1-L5)."""
    if not keep_subjects:
        (wd / "config" / "subjects.tsv").write_text("subject\tlevel\tcontrol_points\n")
    (wd / "config" / "radiographs.tsv").write_text("subject\tannotations\tgeometry\n")


@pytest.fixture(scope="session")
def workflow_run(tmp_path_factory):
    """The whole workflow run once on the bundled example; tests read its results."""
    wd = make_workdir(tmp_path_factory.mktemp("run"))
    snakemake(wd)
    return wd


def schema_default(*keys):
    """The config schema's default at a key path, e.g. ``schema_default("cdt", "edge_length_mm")``:
    the one place a configured value's default is written, for tests that call the
    algorithms directly with the workflow's values."""
    node = schema_defaults()
    for key in keys:
        node = node[key]
    return node


def schema_material(material=None):
    """The ``material`` config section as the workflow reads it: ``material`` with the schema's defaults."""
    return fill_defaults({"material": dict(material or {})})["material"]


#: ``marching_cubes`` keywords with the workflow's values (config ``marching_cubes``: smoothing_iterations,
#: passband); ``RAW_MARCHING_CUBES`` is the unsmoothed contour (0 iterations).
MARCHING_CUBES = dict(schema_default("marching_cubes"))
RAW_MARCHING_CUBES = {**MARCHING_CUBES, "smoothing_iterations": 0}


def mc_surface(mask, **kw):
    """The mask's marching-cubes surface as the workflow makes it (the standard model's ``mc.ply``)."""
    from vertebraflow.meshing.marching_cubes import marching_cubes

    return marching_cubes(mask, **MARCHING_CUBES, **kw)


def ingest_options(**overrides):
    """``read_series`` keywords as the workflow's ingest passes them (config ``ingest`` with the schema's
    defaults, a null ``max_series_mb`` resolved as for a job of unknown memory), with ``overrides``."""
    from vertebraflow.stages.ingest import read_options

    return {**read_options(**schema_default("ingest")), **overrides}


#: ``read_series`` keywords of the workflow's default ingest.
INGEST = ingest_options()


#: ``segment_vertebra`` keywords with the workflow's values (config ``resample_mm`` and ``segmentation``).
SEGMENTATION = {"spacing_mm": schema_default("resample_mm"),
                **{k: schema_default("segmentation", k) for k in ("levels", "bone_classes", "label_dilation_mm")}}
#: ``threshold_masks`` keywords with the workflow's values (config ``segmentation.levels``, ``bone_classes``).
THRESHOLDS = {"n_levels": SEGMENTATION["levels"], "bone_classes": SEGMENTATION["bone_classes"]}


def material_law(**overrides):
    """The workflow's ``MaterialLaw`` (config ``material`` with the schema's defaults), fields replaced by
    ``overrides`` (checked again)."""
    import dataclasses

    from vertebraflow.fe.material import MaterialLaw

    return dataclasses.replace(MaterialLaw.from_config(schema_material()), **overrides)


#: ``fe.assemble`` keywords with the workflow's values (config ``material.bins``, ``bin_spacing``, ``poisson_ratio``).
ASSEMBLE = {"n_bins": schema_default("material", "bins"), "spacing": schema_default("material", "bin_spacing"),
            "poisson_ratio": schema_default("material", "poisson_ratio")}
#: ``map_material`` / ``carry_material`` / ``bin_materials`` keywords with the workflow's values.
POINTS_PER_EDGE = schema_default("material", "points_per_edge")


#: Keywords with the workflow's values: config ``accuracy`` (all_pairs, trials, noise_mm, samples, seed) and
#: ``kriging`` (drift, kernel, nugget, prealign), named as the accuracy functions' parameters.
ACCURACY = dict(schema_default("accuracy"))
KRIGING = dict(schema_default("kriging"))


#: ``reconstruct`` keywords with the workflow's values (config ``radiography.max_ray_gap_mm``, ``sigma_px``).
RADIOGRAPHY = {"max_ray_gap_mm": schema_default("radiography", "max_ray_gap_mm"),
               "default_sigma_px": schema_default("radiography", "sigma_px")}
