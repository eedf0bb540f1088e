"""Failure handling: results/failed.tsv, broken subjects in a --keep-going cohort, a SIGKILL mid-run
(of snakemake, of one job), bad levels through the workflow, a full or read-only results disk, and
(on the same cohort run) determinism and no patient identifier anywhere a run writes.

The first tests build Snakemake's log of one run with Snakemake's own formatter
(``snakemake.logging.DefaultFormatter``, the one its log file uses), for the cases a local run
does not show: a grouped job failing on a cluster (Slurm's OUT_OF_MEMORY), a job retried into
success, a job whose outputs went missing, and stale job logs of an earlier run.

The workflow runs (``slow``) use one level (L3) on a coarse grid (resample_mm 3, Poisson depth 5,
4 mm CDT edges, 100-vertex decimation) so each takes ~20 s; the algorithms are the same.
"""
from __future__ import annotations

import errno
import os
import re
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import pandas as pd
import psutil
import pytest
from snakemake.logging import DefaultFormatter

from vertebraflow import io

from vertebraflow.stages.ingest import ingest
from vertebraflow.workflow.failures import run_started, summarise_failures

from conftest import LUMBAR_DICOM, REPO, schema_default, THORACIC_DICOM, make_workdir, no_subjects, snakemake
from test_dicom_faults import LUMBAR_UID, copy_slices
from test_sheets import write_sheet

#: The config's ingest values, as the workflow passes them.
INGEST = schema_default("ingest")


FMT = DefaultFormatter(show_failed_logs=True)
STAMP = "[Wed Dec 16 01:50:47 2026]"


def job_info(rule, jobid, item, indent=""):
    info = dict(local=False, is_checkpoint=False, rule_name=rule, input=["in"], output=[f"results/{item}.out"],
                log=[f"results/logs/{rule}/{item}.log"], jobid=jobid, benchmark=None, reason="Missing output files",
                wildcards={"level": item}, priority=0, threads=1, resources={"mem_mb": 2000})
    return "\n".join(indent + line for line in FMT._format_job_info(info))


def job_error(rule, jobid, item, exit_line, message=None):
    msg = dict(rule_name=rule, msg=message, rule_msg=message, jobid=jobid, input=["in"],
               output=[f"results/{item}.out"], log=[f"results/logs/{rule}/{item}.log"], conda_env=None,
               shellcmd=None, aux={})
    exception = f"RuleException:\nCalledProcessError in file \"Snakefile\", line 7:\nCommand 'python x.py' {exit_line}."
    return exception + "\n" + STAMP + "\n" + "\n".join(FMT._format_job_error(msg))


def group_error(jobs, message):
    msg = dict(msg=message, aux_logs=[".snakemake/slurm_logs/group_standard/42.log"],
               job_error_info=[dict(rule_name=r, jobid=j, output=[f"results/{i}.out"], log=[f"results/logs/{r}/{i}.log"])
                               for r, j, i in jobs])
    return STAMP + "\n" + "\n".join(FMT._format_group_error(msg))


def write_run(tmp_path, parts, started=None):
    started = started or time.time() - 60
    name = datetime.fromtimestamp(started).strftime("%Y-%m-%dT%H%M%S.%f") + ".snakemake.log"
    log = tmp_path / ".snakemake" / "log" / name
    log.parent.mkdir(parents=True, exist_ok=True)
    log.write_text("Building DAG of jobs...\n" + "\n".join(parts) + "\n")
    assert abs(run_started(log) - started) < 1e-3
    return log


def job_log(tmp_path, rule, item, text, age_s=0):
    path = tmp_path / "results" / "logs" / rule / f"{item}.log"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    if age_s:
        t = time.time() - age_s
        os.utime(path, (t, t))
    return path


def table(tmp_path, log):
    summarise_failures(log, tmp_path / "results" / "failed.tsv", workdir=tmp_path)
    return pd.read_csv(tmp_path / "results" / "failed.tsv", sep="\t", keep_default_na=False)


def test_group_job_killed_on_the_cluster(tmp_path):
    """A Slurm group job killed for memory: the member that was running is blamed, not its finished neighbour."""
    job_log(tmp_path, "ingest", "L3", "2026-12-16 01:50:48,000 INFO vertebraflow: done in 1.00 s\n")
    job_log(tmp_path, "roi", "L3", "2026-12-16 01:50:49,000 INFO vertebraflow: roi ...\n")   # killed mid-way
    job_log(tmp_path, "segment", "L3", "old run\n", age_s=3600)                             # never started
    log = write_run(tmp_path, [
        "Group job standard (jobs in lexicogr. order):",
        job_info("ingest", 7, "L3", indent="    "), job_info("roi", 8, "L3", indent="    "),
        group_error([("ingest", 7, "L3"), ("roi", 8, "L3"), ("segment", 9, "L3")],
                    "SLURM-job '42' failed, SLURM status is: 'OUT_OF_MEMORY'."),
    ])
    got = table(tmp_path, log)
    assert got[["rule", "item"]].values.tolist() == [["roi", "L3"]], got
    assert got["reason"][0] == "SLURM-job '42' failed, SLURM status is: 'OUT_OF_MEMORY'.; no error record in its log"
    assert got["log"][0] == "results/logs/roi/L3.log"


def test_group_member_with_an_error_record_is_blamed(tmp_path):
    job_log(tmp_path, "ingest", "L3", "2026-12-16 01:50:48,000 INFO vertebraflow: done in 1.00 s\n")
    job_log(tmp_path, "roi", "L3", "2026-12-16 01:50:49,000 ERROR vertebraflow: SegmentationError: no bone\n")
    log = write_run(tmp_path, [group_error([("ingest", 7, "L3"), ("roi", 8, "L3")], "SLURM-job '42' failed")])
    got = table(tmp_path, log)
    assert got[["rule", "item", "reason"]].values.tolist() == [["roi", "L3", "SegmentationError: no bone"]]


def test_retried_job_that_finished_is_not_a_failure(tmp_path):
    job_log(tmp_path, "cdt", "L3", "2026-12-16 01:50:49,000 INFO vertebraflow: done in 4.00 s\n")
    job_log(tmp_path, "cdt", "L4", "")
    log = write_run(tmp_path, [
        job_info("cdt", 3, "L3"), job_error("cdt", 3, "L3", "died with <Signals.SIGKILL: 9>"),
        "Trying to restart job 3.", job_info("cdt", 3, "L3"), STAMP, "Finished jobid: 3 (Rule: cdt)",
        job_info("cdt", 4, "L4"), job_error("cdt", 4, "L4", "died with <Signals.SIGABRT: 6>"),
    ])
    got = table(tmp_path, log)
    assert got.values.tolist() == [["cdt", "L4", "killed by signal SIGABRT (6); its log is empty",
                                    "killed by signal SIGABRT (6)", "results/logs/cdt/L4.log"]]


def test_stale_job_log_is_not_taken_for_this_runs_reason(tmp_path):
    """A job that crashed before writing its log: the earlier run's error record in it is not its reason."""
    job_log(tmp_path, "segment", "L2", "2026-01-01 00:00:00,000 ERROR vertebraflow: ValueError: old\n", age_s=3600)
    log = write_run(tmp_path, [job_info("segment", 5, "L2"),
                               job_error("segment", 5, "L2", "returned non-zero exit status 1")])
    got = table(tmp_path, log)
    assert got["reason"].tolist() == ["exit status 1; no log from this run"]


def test_missing_outputs(tmp_path):
    job_log(tmp_path, "landmarks", "L1", "2026-12-16 01:50:49,000 INFO vertebraflow: done in 1.00 s\n")
    log = write_run(tmp_path, [
        job_info("landmarks", 6, "L1"),
        'MissingOutputException in rule landmarks in file "Snakefile", line 4:',
        "Job 6  completed successfully, but some output files are missing. Missing files after 5 seconds.",
    ])
    got = table(tmp_path, log)
    assert got[["rule", "item", "exit"]].values.tolist() == [["landmarks", "L1",
                                                             "finished, but output files are missing"]]


def test_successful_run_writes_an_empty_table(tmp_path):
    job_log(tmp_path, "personalise", "broken", "2026-01-01 00:00:00,000 ERROR vertebraflow: ValueError: x\n",
            age_s=3600)  # an earlier run's failure
    log = write_run(tmp_path, [job_info("tables", 1, "all"), STAMP, "Finished jobid: 1 (Rule: tables)"])
    got = table(tmp_path, log)
    assert got.empty and list(got.columns) == ["rule", "item", "reason", "exit", "log"]


# --- real runs: a --keep-going cohort, kills, determinism, identifiers -----------------------
MESH_FILES = ["mc.ply", "cdt.vtu", "cdt_surface.ply", "decimated.ply", "segmentation.tsv", "volume.nii.gz",
              "mask.nii.gz", "landmarks.csv"]
TARGETS = [f"results/standard/L3/{n}" for n in MESH_FILES if n != "landmarks.csv"]
TARGETS += ["results/tables/mesh_comparison.tsv", "results/tables/segmentation.tsv"]
IDENTIFIERS = [b"ANON^LUMBAR", b"EX0001", b"ANON LUMBAR",
               b"CT abdomen 3mm"]  # the free-text SeriesDescription (de-identification profiles remove it)


def late_failing_points(path):
    """Control points whose pedicles were moved onto each other (both pedicles' midpoints coincide).

    Before the plausibility guards these kriged fine and stopped the spine's indices after
    the .vtm and its pieces were written; now the guards refuse them before anything is written."""
    import numpy as np

    lines = (REPO / "data/subjects/scoliosis_demo/L3.csv").read_text().splitlines()
    pts = {line.split(",")[0]: np.array([float(v) for v in line.split(",")[1:]]) for line in lines[1:]}
    centre = {side: (pts[f"{side}_pedicle_superior"] + pts[f"{side}_pedicle_inferior"]) / 2 for side in ("left", "right")}
    mid = (centre["left"] + centre["right"]) / 2
    for side in ("left", "right"):
        for end in ("superior", "inferior"):
            pts[f"{side}_pedicle_{end}"] = pts[f"{side}_pedicle_{end}"] - centre[side] + mid
    path.write_text("landmark,x,y,z\n" + "".join(f"{k},{float(v[0])!r},{float(v[1])!r},{float(v[2])!r}\n"
                                                 for k, v in pts.items()))


def small_workdir(path, broken=True):
    wd = make_workdir(path)
    v = (wd / "config" / "vertebrae.tsv").read_text().splitlines()
    (wd / "config" / "vertebrae.tsv").write_text("\n".join([v[0]] + [r for r in v if r.startswith("L3\t")]) + "\n")
    rows = ["subject\tlevel\tcontrol_points", "good\tL3\tdata/subjects/scoliosis_demo/L3.csv"]
    if broken:
        bad = (REPO / "data/subjects/scoliosis_demo/L3.csv").read_text().splitlines()
        bad[3] = re.sub(r",[^,]+$", ",nan", bad[3])  # one coordinate NaN
        (wd / "broken_L3.csv").write_text("\n".join(bad) + "\n")
        rows.append("broken\tL3\tbroken_L3.csv")
        late_failing_points(wd / "late_L3.csv")
        rows.append("late\tL3\tlate_L3.csv")
    (wd / "config" / "subjects.tsv").write_text("\n".join(rows) + "\n")
    no_subjects(wd, keep_subjects=True)  # the bundled radiograph subject needs L1-L5
    cfg = (wd / "config" / "config.yaml").read_text()
    for key, value in [("resample_mm", "3.0"), ("poisson_depth", "5"), ("edge_length_mm", "4.0"),
                       ("target_vertices", "100")]:  # a coarse, fast configuration
        cfg, n = re.subn(rf"^(\s*{key}:) [^\s#]+", rf"\g<1> {value}", cfg, flags=re.M)
        assert n == 1, key
    (wd / "config" / "config.yaml").write_text(cfg)
    return wd


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    """The uninterrupted reference: --keep-going over 'good', 'broken' (NaN control point) and
    'late' (pedicles moved onto each other: refused by the plausibility guards). failed.tsv is the hook's."""
    wd = small_workdir(tmp_path_factory.mktemp("cohort"))
    res = snakemake(wd, "--keep-going", check=False)
    return wd, res


@pytest.mark.slow
def test_keep_going_finishes_the_good_subject_and_reports_the_broken_one(cohort):
    wd, res = cohort
    assert res.returncode != 0
    for name in ["spine.vtm", "spine.ply", "spine.png", "indices.json", "deformation.tsv", "vertebrae/L3.ply",
                 "vertebrae/L3_decimated.ply", "vertebrae/L3.vtu"]:
        assert (wd / "results/subjects/good" / name).stat().st_size > 0, name
    for name in MESH_FILES + ["models.png", "landmarks.mrk.json"]:
        assert (wd / "results/standard/L3" / name).stat().st_size > 0, name
    assert (wd / "results/tables/mesh_comparison.tsv").exists()
    assert not list((wd / "results/subjects").glob("broken/*"))  # nothing half-made for it
    log = (wd / "results/logs/personalise/broken.log").read_text()
    assert "ERROR" in log and "broken_L3.csv" in log and "nan" in log.lower(), log
    # 'late' (pedicles moved onto each other) once failed after spine.vtm and its pieces were written and
    # left spine/spine_0.vtp behind; the plausibility guards now refuse it first, naming its file; nothing is left
    late = (wd / "results/logs/personalise/late.log").read_text()
    assert "late_L3.csv" in late and "after the best similarity" in late, late
    assert not (wd / "results/subjects/late").exists() or not list((wd / "results/subjects/late").rglob("*"))
    failed = pd.read_csv(wd / "results/failed.tsv", sep="\t", keep_default_na=False)
    assert list(failed.columns) == ["rule", "item", "reason", "exit", "log"]
    assert failed[["rule", "item"]].values.tolist() == [["personalise", "broken"], ["personalise", "late"]], failed
    assert "broken_L3.csv" in failed["reason"][0] and failed["log"][0].endswith("personalise/broken.log")
    assert failed["exit"].tolist() == ["exit status 1", "exit status 1"]


@pytest.mark.slow
def test_no_patient_identifiers_in_outputs_logs_or_report(cohort):
    wd, _ = cohort
    # a report needs every output of the DAG: drop the broken subject, finish, then report
    sheet = wd / "config" / "subjects.tsv"
    sheet.write_text("".join(line for line in sheet.read_text().splitlines(True)
                             if not line.startswith(("broken", "late"))))
    assert len(pd.read_csv(wd / "results/failed.tsv", sep="\t")) == 2  # the run before
    snakemake(wd)
    # failed.tsv describes the last run only: its failures are gone (the old logs still hold ERROR records)
    assert pd.read_csv(wd / "results/failed.tsv", sep="\t").empty
    assert "ERROR" in (wd / "results/logs/personalise/broken.log").read_text()
    res = snakemake(wd, "--report", "results/report.html", check=False)
    assert (wd / "results/report.html").exists(), res.stdout[-2000:] + res.stderr[-3000:]
    files = [p for p in (wd / "results").rglob("*") if p.is_file()]
    files += [p for p in (wd / ".snakemake" / "log").glob("*") if p.is_file()]
    assert len(files) > 40 and any(p.name == "report.html" for p in files)
    for path in files:
        raw = path.read_bytes()
        for ident in IDENTIFIERS:
            assert ident not in raw, (ident, path)
    # the identifiers are really in the input (the check can fail)
    raw = (LUMBAR_DICOM / "IM0001.dcm").read_bytes()
    assert IDENTIFIERS[0] in raw and IDENTIFIERS[1] in raw and IDENTIFIERS[3] in raw


def _job_stats(text):
    """Rule names in snakemake's 'Job stats' table."""
    block = text.split("Job stats:", 1)[1].split("\n\n", 1)[0]
    rows = [line.split() for line in block.splitlines()]
    return {r[0] for r in rows if len(r) == 2 and r[1].isdigit() and r[0] != "total"}


@pytest.mark.slow
def test_sigkill_mid_cdt_then_rerun_redoes_only_the_unfinished(cohort, tmp_path):
    ref, _ = cohort
    wd = small_workdir(tmp_path / "killed")
    cmd = [str(Path(sys.executable).with_name("snakemake")), "-s", str(REPO / "Snakefile"), "--directory", str(wd),
           "--cores", "2", *TARGETS]
    proc = subprocess.Popen(cmd, cwd=wd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    cdt_log = wd / "results/logs/cdt/L3.log"
    deadline = time.monotonic() + 120
    try:
        while not cdt_log.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)  # the job is importing its libraries or inside Poisson / TetGen
        assert proc.poll() is None and cdt_log.exists(), "snakemake ended before cdt could be interrupted"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the whole group: snakemake and its job scripts
        proc.wait()
    out = wd / "results/standard/L3"
    assert not (out / "cdt.vtu").exists() and not (out / "cdt_surface.ply").exists()
    # whatever carries a final name is complete (identical to the reference); temp names start with '.'
    for path in out.iterdir():
        if not path.name.startswith(".") and path.name in MESH_FILES:
            assert path.read_bytes() == (ref / "results/standard/L3" / path.name).read_bytes(), path.name
    assert list((wd / ".snakemake" / "incomplete").iterdir()), "snakemake should mark the killed job incomplete"

    # SIGKILL leaves snakemake's lock: the next run refuses until `snakemake --unlock`
    assert list((wd / ".snakemake" / "locks").iterdir())
    snakemake(wd, "--unlock")
    res = snakemake(wd, "--rerun-incomplete", *TARGETS)
    ran = _job_stats(res.stdout + res.stderr)
    assert "cdt" in ran and not ran & {"ingest", "roi", "segment"}, ran
    for name in MESH_FILES:  # equal to the uninterrupted run (and so deterministic across runs)
        if name == "landmarks.csv":  # not a target of this run
            continue
        assert (out / name).read_bytes() == (ref / "results/standard/L3" / name).read_bytes(), name
    for table in ["mesh_comparison.tsv", "segmentation.tsv"]:
        a = pd.read_csv(wd / "results/tables" / table, sep="\t")
        b = pd.read_csv(ref / "results/tables" / table, sep="\t")
        keep = [c for c in a.columns if "seconds" not in c]  # wall-clock timings differ
        pd.testing.assert_frame_equal(a[keep], b[keep])


@pytest.mark.slow
def test_volume_is_bitwise_reproducible(cohort, tmp_path):
    ref, _ = cohort
    ingest(LUMBAR_DICOM, tmp_path / "volume.nii.gz", tmp_path / "geometry.json", **INGEST)
    assert (tmp_path / "volume.nii.gz").read_bytes() == (ref / "results/standard/L3/volume.nii.gz").read_bytes()
    a, b = io.read_json(tmp_path / "geometry.json"), io.read_json(ref / "results/standard/L3/geometry.json")
    a.pop("seconds"), b.pop("seconds")  # the only run-dependent field
    assert a == b


# --- full / read-only results disk -------------------------------------------------------


@pytest.fixture
def tiny_fs(tmp_path):
    """A 64 KiB tmpfs (root only); skipped where mounting is not allowed."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_disk_full_gives_clear_error_and_no_output(tiny_fs):
    out = tiny_fs / "L3"
    with pytest.raises(OSError, match=r"ingest: cannot write .*/L3/volume.nii.gz") as err:
        ingest(LUMBAR_DICOM, out / "volume.nii.gz", out / "geometry.json", **INGEST)
    assert err.value.errno in (errno.ENOSPC, errno.EIO)
    assert list(out.iterdir()) == []  # neither a truncated volume nor a temp file


def test_read_only_results_gives_clear_error_and_no_output(tiny_fs):
    (tiny_fs / "L3").mkdir()
    subprocess.run(["mount", "-o", "remount,ro", str(tiny_fs)], check=True)
    with pytest.raises(OSError, match=r"ingest: cannot write .*/L3/volume.nii.gz: Read-only file system") as err:
        ingest(LUMBAR_DICOM, tiny_fs / "L3" / "volume.nii.gz", tiny_fs / "L3" / "geometry.json", **INGEST)
    assert err.value.errno == errno.EROFS
    assert list((tiny_fs / "L3").iterdir()) == []


def test_geometry_write_failure_leaves_neither_output(tmp_path, monkeypatch):
    def full(obj, path):  # the disk fills while the geometry is written
        with io.atomic_output(path):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(io, "write_json", full)
    with pytest.raises(OSError, match=r"cannot write .*geometry.json: No space left on device"):
        ingest(LUMBAR_DICOM, tmp_path / "volume.nii.gz", tmp_path / "geometry.json", **INGEST)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_disk_full_through_the_workflow(tiny_fs, tmp_path):
    wd = small_workdir(tmp_path / "wd", broken=False)
    out = wd / "results/standard/L3"
    out.mkdir(parents=True)
    if subprocess.run(["mount", "--bind", str(tiny_fs), str(out)], capture_output=True).returncode != 0:
        pytest.skip("cannot bind-mount here")
    try:
        res = snakemake(wd, "results/standard/L3/geometry.json", check=False)
        assert res.returncode != 0
        log = (wd / "results/logs/ingest/L3.log").read_text()
        assert "ingest: cannot write results/standard/L3/volume.nii.gz" in log, log
        assert list(out.iterdir()) == []
        # snakemake itself stops in its clean-up here (os.removedirs on the mount point: EBUSY)
        # before its onerror hook, so the table is made from that run's log by hand
        run_log = sorted((wd / ".snakemake" / "log").glob("*.snakemake.log"))[-1]
        table = summarise_failures(run_log, wd / "results/failed.tsv", workdir=wd)
        assert table[["rule", "item"]].values.tolist() == [["ingest", "L3"]]
        assert "cannot write results/standard/L3/volume.nii.gz" in table["reason"][0]
    finally:
        subprocess.run(["umount", "-l", str(out)], check=False)


@pytest.mark.slow
def test_job_killed_with_an_empty_log_is_in_failed_tsv(tmp_path):
    """One job SIGKILLed (as the OOM killer does) mid-run: snakemake carries on (--keep-going) and
    failed.tsv names the job with its exit, although its log holds no error record."""
    wd = small_workdir(tmp_path / "wd", broken=False)
    cmd = [str(Path(sys.executable).with_name("snakemake")), "-s", str(REPO / "Snakefile"), "--directory", str(wd),
           "--cores", "2", "--keep-going", *TARGETS]
    proc = subprocess.Popen(cmd, cwd=wd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    victim = None
    deadline = time.monotonic() + 180
    try:
        while victim is None and proc.poll() is None and time.monotonic() < deadline:
            for child in psutil.Process(proc.pid).children(recursive=True):  # only what this test started
                try:
                    if any(part.endswith(".cdt.py") for part in child.cmdline()):
                        victim = child
                except psutil.NoSuchProcess:
                    continue
            time.sleep(0.05)
        assert victim is not None, "cdt never started"
        victim.send_signal(signal.SIGKILL)
        out, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode != 0
    failed = pd.read_csv(wd / "results/failed.tsv", sep="\t", keep_default_na=False)
    assert failed[["rule", "item"]].values.tolist() == [["cdt", "L3"]], (failed, out[-3000:])
    assert failed["exit"][0] == "killed by signal SIGKILL (9)"
    assert failed["reason"][0] in ("killed by signal SIGKILL (9); no error record in its log",
                                   "killed by signal SIGKILL (9); its log is empty"), failed["reason"][0]
    assert failed["log"][0] == "results/logs/cdt/L3.log"
    assert (wd / "results/standard/L3/mc.ply").exists()  # the rest of the run went on


# --- bad levels through the workflow (ingest / roi / segment only) -------------------------


@pytest.fixture(scope="module")
def bad_level_run(tmp_path_factory):
    """One --keep-going run: L3 names its series in a two-series folder, L2 does not,
    L1 is a crop box in air. Only ingest..marching_cubes targets of these levels."""
    wd = make_workdir(tmp_path_factory.mktemp("hostile"))
    copy_slices(wd / "mixed", src=LUMBAR_DICOM)
    copy_slices(wd / "mixed", src=THORACIC_DICOM)
    # air in front of the patient table: the lumbar scan's first 8 x 8 voxels, 10 slices
    air = "-184,-160,-310,-286,196,223"
    write_sheet(wd / "config" / "vertebrae.tsv", [
        ("L3", "mixed", LUMBAR_UID, "data/ct/lumbar_ct_labels.nii.gz", "29", ""),
        ("L2", "mixed", "", "data/ct/lumbar_ct_labels.nii.gz", "30", ""),
        ("L1", "data/ct/lumbar_ct_dicom", "", "", "", air),
    ])
    no_subjects(wd)
    # --quiet: snakemake's log then lists no jobs, and failed.tsv comes from this run's job logs
    res = snakemake(wd, "--keep-going", "--quiet", "--", "results/standard/L3/geometry.json",
                    "results/standard/L2/geometry.json", "results/standard/L1/mc.ply", check=False)
    return wd, res


@pytest.mark.slow
def test_two_series_through_the_sheet(bad_level_run):
    wd, res = bad_level_run
    assert res.returncode != 0
    geometry = pd.read_json(wd / "results/standard/L3/geometry.json", typ="series")
    assert geometry["slice_count"] == 112 and geometry["series_instance_uid"] == LUMBAR_UID
    log = (wd / "results/logs/ingest/L2.log").read_text()
    assert "DicomError: mixed: 2 series found, pass series_uid (the vertebrae sheet's series_uid column) to choose one" in log
    assert f"SeriesInstanceUID={LUMBAR_UID!r}" in log and "SeriesInstanceUID=''" in log
    assert not (wd / "results/standard/L2/volume.nii.gz").exists()
    assert not (wd / "results/standard/L2/geometry.json").exists()


@pytest.mark.slow
def test_crop_box_in_air_stops_with_segmentation_error(bad_level_run):
    wd, res = bad_level_run
    log = (wd / "results/logs/segment/L1.log").read_text()
    assert "ERROR" in log and "SegmentationError: threshold found no bone in region x -18" in log, log
    assert "(air only)" in log
    for name in ("mask.nii.gz", "segmentation.tsv", "mc.ply"):
        assert not (wd / "results/standard/L1" / name).exists(), name
    assert not (wd / "results/logs/marching_cubes/L1.log").exists()  # never started


@pytest.mark.slow
def test_failed_items_table(bad_level_run):
    wd, _ = bad_level_run
    back = pd.read_csv(wd / "results/failed.tsv", sep="\t")  # written by the onerror hook
    assert list(back.columns) == ["rule", "item", "reason", "exit", "log"]
    assert sorted(zip(back["rule"], back["item"])) == [("ingest", "L2"), ("segment", "L1")]
    reasons = dict(zip(back["item"], back["reason"]))
    assert reasons["L2"].startswith("DicomError: mixed: 2 series found") and LUMBAR_UID in reasons["L2"]
    assert reasons["L1"].startswith("SegmentationError: threshold found no bone")
    assert len(back) == 2
