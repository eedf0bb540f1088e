"""A table of the jobs that failed, from their logs (for ``snakemake --keep-going``).

Every rule logs to ``results/logs/<rule>/<wildcards>.log`` through
:func:`vertebraflow.logs.rule_logging`, which ends a failed job's log with an
``ERROR`` record: ``<time> ERROR <logger>: <ExceptionName>: <message>`` for a
refused input, or ``ERROR <logger>: job failed`` followed by the traceback for
anything else. :func:`summarise_failures` collects those into one TSV (rule,
item, reason, log) so a cohort run reports every broken item in one place; it
is meant for the Snakefile's ``onerror:``/``onsuccess:`` hooks (an empty table
on success, so a stale one never survives a good run).
"""
from __future__ import annotations

import re
from pathlib import Path

import pandas as pd

from .io import write_tsv

COLUMNS = ["rule", "item", "reason", "log"]
_ERROR = re.compile(r"^\S+ \S+ ERROR (?P<logger>[^:\s]+): (?P<text>.*)$")
_EXCEPTION = re.compile(r"^(?P<name>[A-Za-z_][\w.]*(Error|Exception|Interrupt|Exit))(: (?P<message>.*))?$")


def _reason(lines, start):
    """The failure reason from the ERROR record at ``lines[start]`` (plus continuation lines)."""
    text = _ERROR.match(lines[start]).group("text")
    rest = []
    for line in lines[start + 1:]:
        if _ERROR.match(line) or re.match(r"^\d{4}-\d\d-\d\d ", line):
            break
        rest.append(line.rstrip())
    if text.strip() == "job failed":  # an unexpected exception: its last traceback line says what
        last = next((line.strip() for line in reversed(rest) if line.strip()), "")
        return last or "job failed (no traceback)"
    return " ".join([text.strip()] + [r.strip() for r in rest if r.strip()])


def failures(log_dir):
    """Rows (rule, item, reason, log) for every job log under ``log_dir`` that records an error."""
    log_dir = Path(log_dir)
    rows = []
    for log in sorted(log_dir.glob("*/*.log")) if log_dir.is_dir() else []:
        try:
            lines = log.read_text(errors="replace").splitlines()
        except OSError as exc:
            rows.append({"rule": log.parent.name, "item": log.stem, "reason": f"log unreadable: {exc}",
                         "log": str(log)})
            continue
        errors = [i for i, line in enumerate(lines) if _ERROR.match(line)]
        if not errors:
            continue
        reason = _reason(lines, errors[-1])
        rows.append({"rule": log.parent.name, "item": log.stem, "reason": reason, "log": str(log)})
    return rows


def summarise_failures(log_dir="results/logs", out_tsv="results/failed.tsv"):
    """Write ``out_tsv`` (rule, item, reason, log) from the job logs; returns the table.

    Scans ``<log_dir>/<rule>/<item>.log``; a log counts as failed when it holds an
    ``ERROR`` record from :func:`vertebraflow.logs.rule_logging` (the reason is that
    record's ``ExceptionName: message``, or the traceback's last line). Logs of jobs
    that succeeded on a later run are rewritten by that run, so they no longer count.
    The table is written even when empty (header only).
    """
    table = pd.DataFrame(failures(log_dir), columns=COLUMNS)
    write_tsv(table, out_tsv)
    return table
