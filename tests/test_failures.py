"""results/failed.tsv from Snakemake's log of one run, for the cases a local run does not show.

The run logs here are written by Snakemake's own formatter (``snakemake.logging.DefaultFormatter``,
the one its log file uses): a grouped job failing on a cluster (Slurm's OUT_OF_MEMORY), a job
retried into success, a job whose outputs went missing, and stale job logs of an earlier run.
The local runs of tests/test_faults.py and tests/test_hostile_inputs.py cover real failures,
a SIGKILLed job and ``--quiet``.
"""
from __future__ import annotations

import os
import time
from datetime import datetime

import pandas as pd
from snakemake.logging import DefaultFormatter

from vertebraflow.workflow.failures import run_started, summarise_failures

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
