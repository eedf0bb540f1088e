"""Cohorts: the points table, batches of subjects (same results as alone, failures isolated), tables, failed.tsv."""
from __future__ import annotations

import io as io_
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from vertebraflow import io
from vertebraflow.io.control_points import read_points
from vertebraflow.io.points_table import (PointsTableError, is_points_table, load_points_table,
                                          read_subject_points)
from vertebraflow.personalisation.personalise import personalise_vertebrae
from vertebraflow.stages.cohort import cohort_tables, personalise_batch
from vertebraflow.stages.personalise import DEFORMATION_COLUMNS, personalise_subject, read_standards
from vertebraflow.workflow.config import schema_defaults
from vertebraflow.workflow import cohort
from vertebraflow.workflow.failures import summarise_failures

from conftest import make_workdir, snakemake
from test_personalise import affine, box_model, outputs

HEADER = "subject\tlevel\tlandmark\tx\ty\tz\n"


def points_table(path, subjects):
    """Write a points table of ``{subject: {level: {name: xyz}}}``."""
    lines = [HEADER]
    for s, levels in subjects.items():
        for lv, pts in levels.items():
            lines += [f"{s}\t{lv}\t{n}\t" + "\t".join(repr(float(c)) for c in p) + "\n" for n, p in pts.items()]
    path.write_text("".join(lines))
    return path


@pytest.fixture
def boxes(tmp_path):
    """Two standard box 'vertebrae' (L1 above L2) and three subjects' points: two good, one degenerate."""
    standard = {"L1": box_model(tmp_path / "standard" / "L1", 45.0), "L2": box_model(tmp_path / "standard" / "L2", 0.0)}
    initial = {lv: read_points(p["initial"]) for lv, p in standard.items()}
    maps = {"A": {"L1": affine(8.0, [3.0, 0.0, 1.0]), "L2": affine(-4.0, [-1.0, 2.0, 0.0])},
            "B": {"L1": affine(-3.0, [0.0, 1.0, 0.5]), "L2": affine(5.0, [1.0, 0.0, 0.0])}}
    subjects = {s: {lv: {n: m[lv](p) for n, p in initial[lv].items()} for lv in initial} for s, m in maps.items()}
    line = {n: np.array([0.0, 0.0, 10.0 * i]) for i, n in enumerate(initial["L2"])}   # collinear: refused
    subjects["bad"] = {"L1": subjects["A"]["L1"], "L2": line}
    return standard, subjects, tmp_path


# ------------------------------------------------------------------ points table
def test_points_table_is_recognised_read_and_turned_from_ras(tmp_path, boxes):
    _, subjects, _ = boxes
    table = points_table(tmp_path / "points.tsv", {"A": subjects["A"]})
    assert is_points_table(table) and not is_points_table(boxes[0]["L1"]["initial"])
    mapping, digests = load_points_table(table, ["L1", "L2"])
    assert mapping == {"A": {"L1": str(table), "L2": str(table)}} and set(digests) == {"A"}
    got = read_subject_points(table, "A", "L2")
    for n, p in subjects["A"]["L2"].items():
        np.testing.assert_array_equal(got[n], p)
    # the same points in RAS: x and y negated in the file, LPS after reading
    ras = table.read_text().splitlines()
    rows = [ras[0] + "\tcoordinate_system"]
    for line in ras[1:]:
        s, lv, n, x, y, z = line.split("\t")
        rows.append("\t".join([s, lv, n, repr(-float(x)), repr(-float(y)), z, "RAS"]))
    ras_table = tmp_path / "ras.tsv"
    ras_table.write_text("\n".join(rows) + "\n")
    got = read_subject_points(ras_table, "A", "L2")
    for n, p in subjects["A"]["L2"].items():
        np.testing.assert_allclose(got[n], p, rtol=0, atol=1e-12)


def test_points_table_errors_name_row_and_column(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("subject,level,landmark,x,y,z,coordinate_system\n"
                   "S1,L1,endplate_superior_center,1,2,3,LPS\n"
                   "S1,L9,endplate_inferior_center,1,2,3,LPS\n"        # row 3: unknown level
                   "S1,L1,nose_tip,1,2,3,LPS\n"                         # row 4: unknown landmark
                   "S1,L1,left_pedicle_superior,1,abc,3,LPS\n"          # row 5: y not a number
                   "S1,L1,endplate_superior_center,1,2,3,LPS\n"         # row 6: duplicate of row 2
                   "S 2,L1,left_pedicle_inferior,1,2,nan,XYZ\n"         # row 7: id, z, system
                   ",L1,right_pedicle_superior,1,2,3,\n")               # row 8: empty subject
    with pytest.raises(PointsTableError) as err:
        load_points_table(bad, ["L1", "L2"])
    text = str(err.value)
    for expected in ["row 3, column 'level'", "row 4, column 'landmark'", "row 5, column 'y'",
                     "row 6, column 'landmark': duplicate", "(first at row 2)", "row 7, column 'subject'",
                     "row 7, column 'z'", "row 7, column 'coordinate_system'", "row 8, column 'subject': empty"]:
        assert expected in text, (expected, text)
    assert str(bad) in text and "row 2," not in text


@pytest.mark.slow
def test_points_table_validates_10000_subjects_at_once(tmp_path):
    """300,000 rows: one bad cell among them is found and named (vectorised checks)."""
    names = ["endplate_superior_center", "endplate_inferior_center", "left_pedicle_superior",
             "left_pedicle_inferior", "right_pedicle_superior", "right_pedicle_inferior"]
    n = 10_000
    subject = np.repeat([f"S{i:05d}" for i in range(n)], 30)
    level = np.tile(np.repeat(["L1", "L2", "L3", "L4", "L5"], 6), n)
    landmark = np.tile(names, 5 * n)
    xyz = np.random.default_rng(0).normal(size=(30 * n, 3))
    df = pd.DataFrame({"subject": subject, "level": level, "landmark": landmark,
                       "x": xyz[:, 0].astype(str), "y": xyz[:, 1], "z": xyz[:, 2]})
    df.loc[123_456, "x"] = "1,5"
    path = tmp_path / "cohort.tsv"
    df.to_csv(path, sep="\t", index=False)
    with pytest.raises(PointsTableError, match=r"1 problem\(s\):\n  - row 123458, column 'x': '1,5'"):
        load_points_table(path, ["L1", "L2", "L3", "L4", "L5"])
    df.loc[123_456, "x"] = "1.5"
    df.to_csv(path, sep="\t", index=False)
    mapping, digests = load_points_table(path, ["L1", "L2", "L3", "L4", "L5"])
    assert len(mapping) == n == len(digests) and list(mapping)[:2] == ["S00000", "S00001"]


# ------------------------------------------------------------------ batches
def test_batch_equals_alone_and_a_failing_subject_does_not_stop_it(boxes):
    standard, subjects, tmp = boxes
    table = points_table(tmp / "points.tsv", subjects)
    sources = {s: {"L1": str(table), "L2": str(table)} for s in ["A", "bad", "B"]}
    out = {k: tmp / "batch" / f"{k}.tsv" for k in ("status", "deformation", "indices")}
    personalise_batch(sources, standard, **out, **schema_defaults()["kriging"])
    status = pd.read_csv(out["status"], sep="\t", keep_default_na=False)
    assert list(status["subject"]) == ["A", "bad", "B"]
    assert list(status["status"]) == ["ok", "failed", "ok"]
    assert "collinear" in status.loc[1, "reason"] and str(table) in status.loc[1, "reason"]
    batch_rows = pd.read_csv(out["deformation"], sep="\t", keep_default_na=False)
    batch_index = pd.read_csv(out["indices"], sep="\t", keep_default_na=False)
    assert list(batch_rows["subject"]) == ["A", "A", "B", "B"] and list(batch_index["subject"]) == ["A", "B"]
    for s in ["A", "B"]:
        o = outputs(tmp / "alone" / s)
        personalise_subject(s, ["L1", "L2"], standard, sources[s], vertebrae=o.vertebrae,
                            deformation=o.deformation, vtm=o.vtm, ply=o.ply, png=o.png, indices=o.indices,
                            **schema_defaults()["kriging"])
        alone = pd.read_csv(o.deformation, sep="\t", keep_default_na=False)
        mine = batch_rows[batch_rows["subject"] == s].reset_index(drop=True)
        keep = [c for c in alone.columns if not c.endswith("_seconds")]
        pd.testing.assert_frame_equal(mine[keep], alone[keep], check_exact=True)
        measured = io.read_json(o.indices)
        row = batch_index[batch_index["subject"] == s].iloc[0]
        for lv in ["L1", "L2"]:
            assert abs(row[f"axial_rotation_{lv}_deg"] - measured["axial_rotation_deg"][lv]) <= 1e-12 + 1e-6 * abs(
                measured["axial_rotation_deg"][lv])  # %.6g in the table
    # in memory the moved meshes of a subject are bitwise those of the subject alone, after other subjects
    standards = read_standards(["L1", "L2"], standard)
    finals = {lv: read_subject_points(table, "B", lv) for lv in ["L1", "L2"]}
    personalise_vertebrae("A", ["L1", "L2"], standards, {lv: read_subject_points(table, "A", lv) for lv in finals},
                          **schema_defaults()["kriging"])
    after, _, _ = personalise_vertebrae("B", ["L1", "L2"], standards, finals, **schema_defaults()["kriging"])
    first, _, _ = personalise_vertebrae("B", ["L1", "L2"], read_standards(["L1", "L2"], standard), finals,
                                    **schema_defaults()["kriging"])
    for lv in finals:
        for part in ("surface", "decimated", "tets"):
            assert after[lv][part][0].tobytes() == first[lv][part][0].tobytes()
    # the alone run's vertebra file is what the moved mesh writes
    v, _ = io.read_ply(tmp / "alone" / "B" / "vertebrae" / "L2.ply")
    np.testing.assert_array_equal(v, first["L2"]["surface"][0].astype(v.dtype))


def test_cohort_tables_join_batches_in_subject_order_without_timings(boxes):
    standard, subjects, tmp = boxes
    table = points_table(tmp / "points.tsv", subjects)
    parts = {}
    for batch, members in {"b0000": ["B", "bad"], "b0001": ["A"]}.items():
        parts[batch] = {k: tmp / batch / f"{k}.tsv" for k in ("status", "deformation", "indices")}
        personalise_batch({s: {"L1": str(table), "L2": str(table)} for s in members}, standard, **parts[batch],
                          **schema_defaults()["kriging"])
    out = {k: tmp / "tables" / f"{k}.tsv" for k in ("status", "deformation", "indices")}
    cohort_tables(*[[p[k] for p in parts.values()] for k in ("status", "deformation", "indices")], **out)
    deformation = pd.read_csv(out["deformation"], sep="\t")
    assert list(deformation["subject"]) == ["A", "A", "B", "B"]
    assert not [c for c in deformation.columns if "seconds" in c]
    status = pd.read_csv(out["status"], sep="\t", keep_default_na=False)
    assert list(status["subject"]) == ["A", "B", "bad"] and list(status["status"]) == ["ok", "ok", "failed"]
    indices = pd.read_csv(out["indices"], sep="\t")
    assert list(indices.columns[-3:]) == ["axial_rotation_L1_deg", "axial_rotation_L2_deg", "warnings"]


# ------------------------------------------------------------------ batches and failed.tsv
def test_batches_are_sheet_order_blocks_stable_when_appending():
    subjects = {f"s{i}": {} for i in range(7)}
    first = cohort.batches(subjects, 3)
    assert first == {"b0000": ["s0", "s1", "s2"], "b0001": ["s3", "s4", "s5"], "b0002": ["s6"]}
    subjects |= {"s7": {}, "s8": {}, "s9": {}}
    second = cohort.batches(subjects, 3)
    assert [b for b in second if second[b] != first.get(b)] == ["b0002", "b0003"]


def test_failed_tsv_lists_batch_failures_keeps_one_table_per_run_and_drops_removed_subjects(tmp_path):
    status = tmp_path / "results/cohort/batches/b0000/status.tsv"
    io.write_rows_tsv([{"subject": "S1", "status": "ok", "levels": "L1", "reason": ""},
                       {"subject": "S2", "status": "failed", "levels": "L1", "reason": "ControlPointError: collinear"}],
                      ["subject", "status", "levels", "reason"], status)
    logs = tmp_path / ".snakemake/log"
    logs.mkdir(parents=True)
    runs = []
    for stamp in ("2026-12-18T100000.000001", "2026-12-18T100001.000002"):
        runs.append(logs / f"{stamp}.snakemake.log")
        runs[-1].write_text("Building DAG of jobs...\nlocalrule all:\n    jobid: 0\n")
    for run in runs:   # two runs, e.g. of different targets at the same time
        table = summarise_failures([str(run)], "results/failed.tsv", workdir=tmp_path,
                                   status_tables={"b0000": status})
        assert list(table["item"]) == ["S2"] and table.loc[0, "log"] == "results/logs/personalise_batch/b0000.log"
    per_run = sorted((tmp_path / "results/logs/runs").glob("*.failed.tsv"))
    assert [p.name for p in per_run] == ["2026-12-18T100000.000001.failed.tsv", "2026-12-18T100001.000002.failed.tsv"]
    failed = tmp_path / "results/failed.tsv"
    with failed.open("a") as fh:
        fh.write("personalise\tgone\tno points\texit status 1\tresults/logs/personalise/gone.log\n"
                 "cohort_tables\tcohort\tboom\texit status 1\tresults/logs/tables/cohort.log\n")
    cohort.prune_failed(failed, {"S1": {}, "S2": {}}, ["L1"])
    assert list(pd.read_csv(failed, sep="\t")["item"]) == ["S2", "cohort"]
    cohort.prune_failed(failed, {"S1": {}}, ["L1"])   # S2 dropped from the sheet
    assert list(pd.read_csv(failed, sep="\t")["item"]) == ["cohort"]


# ------------------------------------------------------------------ the workflow, batched
def dry_jobs(wd, *args):
    """{rule: [wildcards text, ...]} of the jobs a dry run would run."""
    res = snakemake(wd, "-n", *args)
    jobs, rule = {}, None
    for line in (res.stdout + res.stderr).splitlines():
        if line.startswith(("rule ", "localrule ")):
            rule = line.split()[1].rstrip(":")
            jobs.setdefault(rule, [])
        elif rule and line.strip().startswith("wildcards:"):
            jobs[rule].append(line.split(":", 1)[1].strip())
    return jobs


def _standard_workdir(tmp_path_factory, request, name, subjects, degenerate):
    """A working directory with finished standard models and a points table of `subjects`
    generated subjects (the `degenerate`-th one degenerate).

    The standard models come from the session's full run, or from the finished working
    directory ``VERTEBRAFLOW_STANDARD_FROM`` names (to skip rebuilding them).
    """
    import os
    import shutil

    from make_cohort import make_cohort

    src = os.environ.get("VERTEBRAFLOW_STANDARD_FROM")
    base = Path(src) if src else request.getfixturevalue("workflow_run")
    wd = make_workdir(tmp_path_factory.mktemp(name))
    shutil.copytree(base / "results" / "standard", wd / "results" / "standard")   # mtimes kept
    (wd / "results" / "tables").mkdir()
    for table in ("mesh_comparison.tsv", "segmentation.tsv", "personalisation_accuracy.tsv",
                  "personalisation_accuracy.png"):
        shutil.copy2(base / "results" / "tables" / table, wd / "results" / "tables" / table)
    make_cohort(wd / "results/standard", LEVELS5, subjects, wd / "cohort", wd / "config/points.tsv",
                table=True, degenerate=degenerate)
    return wd, make_cohort


@pytest.fixture(scope="module")
def cohort_wd(tmp_path_factory, request):
    """Finished standard models and a 7-subject points table (the 5th degenerate)."""
    return _standard_workdir(tmp_path_factory, request, "cohort", 7, 5)


LEVELS5 = ["L1", "L2", "L3", "L4", "L5"]
LEAN = ["--config", "subjects=config/points.tsv", "radiographs=null", "cohort={batch_size: 3, outputs: [tables]}",
        "--rerun-triggers", "mtime", "params", "input"]


@pytest.mark.slow
def test_a_batched_lean_cohort_isolates_failures_and_reruns_only_what_changed(cohort_wd):
    wd, make_cohort = cohort_wd
    snakemake(wd, *LEAN)
    assert not (wd / "results/subjects").exists()          # tables only: no per-subject file
    status = pd.read_csv(wd / "results/tables/subjects.tsv", sep="\t", keep_default_na=False)
    assert list(status.loc[status["status"] == "failed", "subject"]) == ["cohort0005"]
    failed = pd.read_csv(wd / "results/failed.tsv", sep="\t")
    assert list(failed["item"]) == ["cohort0005"] and "collinear" in failed.loc[0, "reason"]
    deformation = pd.read_csv(wd / "results/tables/deformation.tsv", sep="\t")
    assert sorted(set(deformation["subject"])) == [f"cohort{i:04d}" for i in (1, 2, 3, 4, 6, 7)]
    indices = pd.read_csv(wd / "results/tables/indices.tsv", sep="\t")
    assert len(indices) == 6 and indices["cobb_deg"].notna().all()
    # appending a subject reruns its batch (b0002) and the cohort tables only
    make_cohort(wd / "results/standard", LEVELS5, 8, wd / "cohort", wd / "config/points.tsv", table=True, degenerate=5)
    jobs = dry_jobs(wd, *LEAN)
    assert jobs.get("personalise_batch") == ["batch=b0002"] and "cohort_tables" in jobs
    # a kriging value reruns every batch
    jobs = dry_jobs(wd, *LEAN[:-4], "kriging={nugget: 0.01}", *LEAN[-4:])
    assert sorted(jobs.get("personalise_batch", [])) == ["batch=b0000", "batch=b0001", "batch=b0002"]
    # a subject's heavy output afterwards, by target: its own jobs, not its batch
    jobs = dry_jobs(wd, "results/subjects/cohort0002/fe/cohort0002.inp", *LEAN)
    assert set(jobs) == {"personalise", "fe_subject"}
    snakemake(wd, "results/subjects/cohort0002/fe/cohort0002.inp", *LEAN)  # its points come from the table
    assert "NSET=L3_endplate_superior" in (wd / "results/subjects/cohort0002/fe/cohort0002.inp").read_text()
    # the failing subject removed from the table: failed.tsv no longer names it
    table = wd / "config/points.tsv"
    table.write_text("".join(line for line in table.read_text().splitlines(True) if not line.startswith("cohort0005")))
    snakemake(wd, *LEAN)
    assert pd.read_csv(wd / "results/failed.tsv", sep="\t").empty


def test_timing_columns_end_in_seconds_and_stay_out_of_the_cohort_table(boxes):
    """docs/faults.md, "Repeatability": two runs give the same tables except the `*_seconds` columns."""
    from vertebraflow.stages.personalise import COHORT_DEFORMATION_COLUMNS, DEFORMATION_COLUMNS

    standard, subjects, tmp = boxes
    table = points_table(tmp / "points.tsv", {"A": subjects["A"]})
    o = outputs(tmp / "A")
    personalise_subject("A", ["L1", "L2"], standard, {"L1": str(table), "L2": str(table)}, vertebrae=o.vertebrae,
                        deformation=o.deformation, vtm=o.vtm, ply=o.ply, png=o.png, indices=o.indices,
                        **schema_defaults()["kriging"])
    columns = list(pd.read_csv(o.deformation, sep="\t").columns)
    assert "kriging_seconds" in columns and "seconds" not in columns
    assert [c for c in DEFORMATION_COLUMNS if "second" in c] == ["kriging_seconds"]
    assert not [c for c in COHORT_DEFORMATION_COLUMNS if "second" in c]


# ------------------------------------------------------------------ large cohorts: the batches write the files
@pytest.fixture(scope="module")
def heavy_wd(tmp_path_factory, request):
    """Finished standard models and a 4-subject points table (the 3rd degenerate), for batches that write files."""
    return _standard_workdir(tmp_path_factory, request, "heavy", 4, 3)


HEAVY = ["--config", "subjects=config/points.tsv", "radiographs=null", "cohort={batch_size: 2, subject_jobs_up_to: 0}",
         "--rerun-triggers", "mtime", "params", "input"]


@pytest.mark.slow
def test_batches_write_each_subjects_files_as_its_own_jobs_do(heavy_wd):
    wd, make_cohort = heavy_wd
    jobs = dry_jobs(wd, *HEAVY)
    assert not {"personalise", "fe_subject", "viewer_subject"} & set(jobs)   # one computation per subject
    assert sorted(jobs["personalise_batch"]) == ["batch=b0000", "batch=b0001"]
    snakemake(wd, *HEAVY)
    subjects = wd / "results/subjects"
    assert sorted(p.name for p in subjects.iterdir()) == ["cohort0001", "cohort0002", "cohort0004"]
    failed = pd.read_csv(wd / "results/failed.tsv", sep="\t")
    assert list(failed["item"]) == ["cohort0003"]                      # failed inside b0001, no file of it
    manifest = pd.read_csv(wd / "results/cohort/batches/b0001/files.tsv", sep="\t")
    assert set(manifest["subject"]) == {"cohort0004"}
    assert all((wd / p).stat().st_size == b for p, b in zip(manifest["path"], manifest["bytes"]))
    assert {"results/subjects/cohort0004/fe/cohort0004.inp", "results/subjects/cohort0004/viewer.html",
            "results/subjects/cohort0004/spine.png", "results/subjects/cohort0004/vertebrae/L3.vtu"} \
        <= set(manifest["path"])
    # the same subject from its own jobs (a small cohort's way), byte for byte
    batch = {p.relative_to(subjects / "cohort0002"): p.read_bytes()
             for p in (subjects / "cohort0002").rglob("*") if p.is_file()}
    small = [a.replace("subject_jobs_up_to: 0", "subject_jobs_up_to: 50") for a in HEAVY]
    snakemake(wd, *small, "--forcerun", "personalise", "fe_subject", "viewer_subject", "--",
              "results/subjects/cohort0002/fe/cohort0002.inp", "results/subjects/cohort0002/viewer.html")
    alone = {p.relative_to(subjects / "cohort0002"): p.read_bytes() for p in (subjects / "cohort0002").rglob("*")
             if p.is_file() and p.name != ".snakemake_timestamp"}
    assert set(alone) == set(batch) and len(alone) > 20
    for rel in alone:
        if rel.name == "deformation.tsv":   # its kriging_seconds column is a timing
            keep = [c for c in DEFORMATION_COLUMNS if not c.endswith("_seconds")]
            a, b = (pd.read_csv(io_.BytesIO(x[rel]), sep="\t")[keep] for x in (alone, batch))
            pd.testing.assert_frame_equal(a, b, check_exact=True)
        else:
            assert alone[rel] == batch[rel], rel
    # appending a subject reruns only the last batch (and the tables)
    make_cohort(wd / "results/standard", LEVELS5, 5, wd / "cohort", wd / "config/points.tsv", table=True, degenerate=3)
    jobs = dry_jobs(wd, *HEAVY)
    assert jobs.get("personalise_batch") == ["batch=b0002"]
    assert not {"personalise", "fe_subject", "viewer_subject"} & set(jobs)


def test_batch_files_of_a_subject_that_now_fails_are_removed(boxes):
    """A batch writes each subject's files and lists them; rerun with a subject's points made
    degenerate, that subject keeps none of its earlier files, the others are rewritten."""
    from vertebraflow.stages.batch_files import SubjectFiles

    standard, subjects, tmp = boxes
    table = points_table(tmp / "points.tsv", {s: subjects[s] for s in ("A", "B")})
    sources = {s: {"L1": str(table), "L2": str(table)} for s in ("A", "B")}
    out = {k: tmp / "batch" / f"{k}.tsv" for k in ("status", "deformation", "indices")}
    root = tmp / "subjects"
    files = SubjectFiles(root, ["meshes", "spine"], schema_defaults()["fe"]["formats"])
    personalise_batch(sources, standard, **out, files=files, manifest=tmp / "batch" / "files.tsv",
                      **schema_defaults()["kriging"])
    manifest = pd.read_csv(tmp / "batch" / "files.tsv", sep="\t")
    assert set(manifest["subject"]) == {"A", "B"} and (root / "A" / "vertebrae" / "L2.vtu").is_file()
    assert {Path(p).name for p in manifest["path"]} >= {"L1.ply", "L2_decimated.ply", "spine.vtm", "spine.ply",
                                                        "deformation.tsv", "indices.json"}
    assert not (root / "A" / "spine.png").exists()                 # picture not chosen
    points_table(tmp / "points.tsv", {"A": subjects["bad"], "B": subjects["B"]})
    files = SubjectFiles(root, ["meshes", "spine"], schema_defaults()["fe"]["formats"])
    status = personalise_batch(sources, standard, **out, files=files, manifest=tmp / "batch" / "files.tsv",
                      **schema_defaults()["kriging"])
    assert [r["status"] for r in status] == ["failed", "ok"]
    assert not (root / "A").exists() or not any(p.is_file() for p in (root / "A").rglob("*"))
    assert set(pd.read_csv(tmp / "batch" / "files.tsv", sep="\t")["subject"]) == {"B"}
    assert (root / "B" / "spine.vtm").is_file()
