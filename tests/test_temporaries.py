"""Killed and stopped jobs leave no temporary file a later run keeps.

A real writer (the FE export of a model of some 300,000 tets, tens of MB) is started in
a child process and stopped while its temporary exists: with SIGTERM (Slurm's time limit
and ``scancel``) it removes the temporary itself; after SIGKILL the temporary stays until
the next writer of that output removes it. The ``slow`` test does the same to a
``fe_subject`` job of the workflow, through Snakemake.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vertebraflow import io
from vertebraflow.io.temporaries import remove_stale_temporaries

from conftest import ASSEMBLE, REPO, snakemake

TESTS = Path(__file__).resolve().parent
OUTPUTS = ["L3.inp", "L3.msh", "L3.feb", "materials.tsv"]

CHILD = """
import sys
import numpy as np
sys.path.insert(0, {tests!r})
from test_material import ball_tets
from vertebraflow.fe import export as fe

nodes, tets = ball_tets((0.0, 0.0, 0.0))
n = max(1, 300_000 // len(tets))
allnodes = np.concatenate([nodes + [30.0 * i, 0.0, 0.0] for i in range(n)])
alltets = np.concatenate([tets + i * len(nodes) for i in range(n)])
model = fe.assemble([fe.FEPart("L3", allnodes, alltets, np.geomspace(50, 5000, len(alltets)),
                               np.full(len(alltets), 0.5))], **{assemble!r})
out = {out!r}
fe.write_all(model, inp=out + "/L3.inp", msh=out + "/L3.msh", feb=out + "/L3.feb", materials=out + "/materials.tsv")
"""


def hidden(folder):
    return sorted(p.name for p in Path(folder).iterdir() if p.name.startswith(".")) if Path(folder).is_dir() else []


def start_and_stop(out, sig, group=False, cmd=None, watch=None, timeout=300):
    """Start the writer, wait until one of its temporaries exists in ``watch``, send ``sig``; returns
    (exit status, the temporaries seen while it wrote)."""
    cmd = cmd or [sys.executable, "-c", CHILD.format(tests=str(TESTS), out=str(out), assemble=ASSEMBLE)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=group)
    watch, seen, t0 = Path(watch or out), [], time.monotonic()
    while not seen and proc.poll() is None and time.monotonic() - t0 < timeout:
        seen = hidden(watch)
        time.sleep(0.01)
    assert seen, f"no temporary seen while writing; the writer ended with {proc.poll()}: {proc.stderr.read()[-2000:]}"
    os.killpg(proc.pid, sig) if group else proc.send_signal(sig)
    proc.wait(timeout=120)
    return proc.returncode, seen


def rerun(out):
    subprocess.run([sys.executable, "-c", CHILD.format(tests=str(TESTS), out=str(out), assemble=ASSEMBLE)], check=True)


def test_sigterm_removes_the_temporary_on_the_way_out(tmp_path):
    status, seen = start_and_stop(tmp_path, signal.SIGTERM)
    assert status == 128 + signal.SIGTERM  # SystemExit(143): the writer's cleanup ran
    assert any(".L3." in name for name in seen)
    assert hidden(tmp_path) == []
    assert not any((tmp_path / name).exists() for name in OUTPUTS[1:])  # nothing after the stop is written
    rerun(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(OUTPUTS)


def test_sigkill_leaves_a_temporary_that_the_rerun_removes(tmp_path):
    status, seen = start_and_stop(tmp_path, signal.SIGKILL)
    assert status == -signal.SIGKILL
    left = hidden(tmp_path)
    assert left and all(name.startswith(".L3.") for name in left), left  # nothing can run on SIGKILL
    rerun(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(OUTPUTS)


def test_stale_temporaries_of_other_outputs_are_kept(tmp_path):
    """Only the temporaries of the output being written are removed: names are matched exactly."""
    for name in (".L3.inp.abcd1234.inp", ".L3.inp.old.abcd1234", ".L4.inp.abcd1234.inp", ".L3.inp.notmine",
                 ".L3.inpx.abcd1234.inp"):
        (tmp_path / name).write_text("x")
    (tmp_path / ".L3.inp.zzzz9999").mkdir()
    removed = remove_stale_temporaries(tmp_path / "L3.inp")
    assert sorted(p.name for p in removed) == [".L3.inp.abcd1234.inp", ".L3.inp.old.abcd1234", ".L3.inp.zzzz9999"]
    with io.atomic_output(tmp_path / "L4.inp") as tmp:
        Path(tmp).write_text("model")
    assert sorted(hidden(tmp_path)) == [".L3.inp.notmine", ".L3.inpx.abcd1234.inp"]


def test_a_killed_folder_writer_leaves_nothing_after_the_rerun(tmp_path):
    code = ("import os, signal\nfrom vertebraflow import io\n"
            f"with io.atomic_directory({str(tmp_path / 'vertebrae')!r}) as d:\n"
            "    (d / 'L3.ply').write_text('x')\n    os.kill(os.getpid(), signal.SIGKILL)\n")
    assert subprocess.run([sys.executable, "-c", code]).returncode == -signal.SIGKILL
    assert len(hidden(tmp_path)) == 1
    with io.atomic_directory(tmp_path / "vertebrae") as d:
        (d / "L3.ply").write_text("y")
    assert [p.name for p in tmp_path.iterdir()] == ["vertebrae"]


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_a_stopped_fe_subject_job_leaves_nothing_after_the_rerun(workflow_run, sig):
    """The issue's case: Snakemake and its job stopped together (as scancel stops a job step)."""
    wd = workflow_run
    subject = "scoliosis_demo"
    fe = wd / "results" / "subjects" / subject / "fe"
    clean = sorted(p.name for p in fe.iterdir())
    for p in fe.iterdir():
        p.unlink()
    cmd = [str(Path(sys.executable).with_name("snakemake")), "-s", str(REPO / "Snakefile"), "--directory",
           str(wd), "--cores", "1", f"results/subjects/{subject}/fe/{subject}.inp"]
    start_and_stop(fe, sig, group=True, cmd=cmd, watch=fe)
    if sig == signal.SIGKILL:
        snakemake(wd, "--unlock")
    snakemake(wd, f"results/subjects/{subject}/fe/{subject}.inp")
    assert sorted(p.name for p in fe.iterdir()) == clean
