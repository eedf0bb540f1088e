#!/usr/bin/env python3
"""A real single-node Slurm cluster on this machine, for tests and CI.

    python tests/slurm/cluster.py check        # exit 0 if the Slurm commands are installed
    python tests/slurm/cluster.py install      # apt-get install what is missing (root only)
    python tests/slurm/cluster.py up   DIR     # write DIR/slurm.conf, start munged, slurmctld, slurmd
    python tests/slurm/cluster.py down DIR     # cancel our jobs, stop the daemons we started (by PID)

Follows ../shared/reference/slurm-on-one-machine.md (Debian 12, Slurm 22.05): bound to
127.0.0.1, state/spool/logs under DIR, /etc/slurm/slurm.conf a symlink to DIR/slurm.conf
(the jobstep plugin clears SLURM_CONF), no slurmdbd (the profile polls with squeue, so
MinJobAge is long). Daemons run in the foreground as our children; their PIDs are written
to DIR/pids.json and only those PIDs are ever signalled.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

PACKAGES = ["munge", "slurmctld", "slurmd", "slurm-client"]
COMMANDS = ["munged", "slurmctld", "slurmd", "sbatch", "squeue", "sinfo", "scontrol"]
SBIN = ["/usr/sbin", "/usr/bin", "/sbin", "/bin"]
ETC_CONF = Path("/etc/slurm/slurm.conf")
MUNGE_SOCKET = Path("/run/munge/munge.socket.2")

CONF = """\
# Written by tests/slurm/cluster.py: a one-node test cluster bound to 127.0.0.1.
ClusterName=ci
SlurmctldHost=localhost
SlurmUser=root
AuthType=auth/munge
CredType=cred/munge
CommunicationParameters=NoCtldInAddrAny,NoInAddrAny
StateSaveLocation={d}/ctld
SlurmdSpoolDir={d}/d
SlurmctldPidFile={d}/slurmctld.pid
SlurmdPidFile={d}/slurmd.pid
SlurmctldLogFile={d}/slurmctld.log
SlurmdLogFile={d}/slurmd.log
MailProg=/bin/true
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
DefMemPerCPU=1000
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
ReturnToService=2
MinJobAge=3600
SchedulerType=sched/backfill
NodeName=localhost NodeAddr=127.0.0.1 CPUs={cpus} RealMemory={mem_mb} State=UNKNOWN
PartitionName=debug Nodes=localhost Default=YES MaxTime=INFINITE State=UP
"""


def which(cmd: str) -> str | None:
    path = os.pathsep.join([os.environ.get("PATH", ""), *SBIN])
    return shutil.which(cmd, path=path)


def missing_commands() -> list[str]:
    return [c for c in COMMANDS if which(c) is None]


def install(timeout: int = 300) -> str | None:
    """Install the Slurm packages if any command is missing. Returns None, or why Slurm is unavailable."""
    if not missing_commands():
        return None
    if os.geteuid() != 0:
        return f"Slurm is not installed ({', '.join(missing_commands())} missing) and we are not root"
    if which("apt-get") is None:
        return "Slurm is not installed and there is no apt-get to install it"
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    for cmd in (["apt-get", "update", "-qq"],
                ["apt-get", "install", "-y", "-qq", "--no-install-recommends", *PACKAGES]):
        try:
            res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return f"`{' '.join(cmd)}` timed out after {timeout} s"
        if res.returncode != 0:
            return f"`{' '.join(cmd)}` failed: {res.stderr.strip()[-500:]}"
    if missing_commands():
        return f"Slurm packages installed but {', '.join(missing_commands())} still missing"
    return None


def _mem_mb() -> int:
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemTotal:"):
            return int(line.split()[1]) // 1024 - 1024
    raise RuntimeError("no MemTotal in /proc/meminfo")


def _pids(d: Path) -> dict:
    f = d / "pids.json"
    return json.loads(f.read_text()) if f.exists() else {}


def _save_pid(d: Path, name: str, pid: int) -> None:
    pids = _pids(d)
    pids[name] = pid
    (d / "pids.json").write_text(json.dumps(pids, indent=1))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie child of ours counts as gone
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _munge_works() -> bool:
    munge, unmunge = which("munge"), which("unmunge")
    if not (munge and unmunge):
        return False
    try:
        cred = subprocess.run([munge, "-n"], capture_output=True, timeout=10)
        if cred.returncode != 0:
            return False
        return subprocess.run([unmunge], input=cred.stdout, capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def _wait(what: str, ok, timeout: float, d: Path) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if ok():
            return
        time.sleep(0.5)
    logs = "".join(f"\n--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(d.glob("*.log")) if p.exists())
    raise RuntimeError(f"timed out after {timeout} s waiting for {what}{logs}")


def _start(d: Path, name: str, cmd: list[str], **kw) -> subprocess.Popen:
    log = open(d / f"{name}.stdout.log", "ab")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True, **kw)
    _save_pid(d, name, proc.pid)
    return proc


def sinfo_state() -> str:
    try:
        res = subprocess.run([which("sinfo"), "-h", "-N", "-o", "%T"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return res.stdout.strip() if res.returncode == 0 else ""


def up(d: Path, timeout: float = 60) -> dict:
    """Start the cluster with its state under ``d``; returns {daemon: pid} of what we started."""
    d = Path(d).resolve()
    for sub in ("ctld", "d"):
        (d / sub).mkdir(parents=True, exist_ok=True)
    conf = d / "slurm.conf"
    conf.write_text(CONF.format(d=d, cpus=os.cpu_count() or 1, mem_mb=_mem_mb()))
    ETC_CONF.parent.mkdir(parents=True, exist_ok=True)
    if ETC_CONF.is_symlink() or not ETC_CONF.exists():
        # a symlink (ours, maybe from an earlier run) is replaced; a real file is never touched
        ETC_CONF.unlink(missing_ok=True)
        ETC_CONF.symlink_to(conf)
        (d / "etc_symlink").write_text(str(ETC_CONF))
    else:
        raise RuntimeError(f"{ETC_CONF} is a real file (a cluster of this machine?): not replacing it")

    if not _munge_works():
        subprocess.run(["install", "-d", "-o", "munge", "-g", "munge", "-m", "0755", "/run/munge"], check=True)
        _start(d, "munged", [which("munged"), "-F"], user="munge", group="munge")
        _wait("munged", _munge_works, 20, d)
    _start(d, "slurmctld", [which("slurmctld"), "-D", "-f", str(conf)])
    _wait("slurmctld", lambda: subprocess.run([which("scontrol"), "ping"], capture_output=True,
                                              text=True).stdout.count("UP") > 0, timeout, d)
    _start(d, "slurmd", [which("slurmd"), "-D", "-N", "localhost", "-f", str(conf)])
    _wait("node idle in sinfo", lambda: sinfo_state() == "idle", timeout, d)
    return _pids(d)


def _our_job_ids() -> list[str]:
    squeue = which("squeue")
    if squeue is None:
        return []
    try:
        res = subprocess.run([squeue, "-h", "-t", "PENDING,RUNNING,CONFIGURING,COMPLETING,SUSPENDED",
                              "-o", "%i"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return []
    return res.stdout.split() if res.returncode == 0 else []


def down(d: Path) -> None:
    """Cancel jobs left on our cluster, then stop the daemons we started, by their PIDs."""
    d = Path(d).resolve()
    pids = _pids(d)
    if pids.get("slurmctld") and _alive(pids["slurmctld"]):
        # every job on this cluster is ours (the cluster's state lives in d)
        jobs = _our_job_ids()
        if jobs:
            subprocess.run([which("scancel"), *jobs], capture_output=True, timeout=20)
            end = time.monotonic() + 20
            while _our_job_ids() and time.monotonic() < end:
                time.sleep(0.5)
    for name in ("slurmd", "slurmctld", "munged"):
        pid = pids.get(name)
        if not pid or not _alive(pid):
            continue
        os.kill(pid, signal.SIGTERM)
        end = time.monotonic() + 15
        while _alive(pid) and time.monotonic() < end:
            time.sleep(0.2)
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)
        try:
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            pass
    if (d / "etc_symlink").exists() and ETC_CONF.is_symlink() and Path(os.readlink(ETC_CONF)) == d / "slurm.conf":
        ETC_CONF.unlink()
    (d / "pids.json").unlink(missing_ok=True)


def main(argv: list[str]) -> int:
    if argv == ["check"]:
        missing = missing_commands()
        if missing:
            print(f"Slurm missing: {', '.join(missing)}", file=sys.stderr)
        return 1 if missing else 0
    if argv == ["install"]:
        why = install()
        if why:
            print(f"Slurm unavailable: {why}", file=sys.stderr)
            return 1
        print("Slurm installed")
        return 0
    if len(argv) == 2 and argv[0] in ("up", "down"):
        d = Path(argv[1])
        if argv[0] == "up":
            t = time.monotonic()
            pids = up(d)
            print(f"Slurm up in {time.monotonic() - t:.1f} s: {pids}")
        else:
            down(d)
            print("Slurm down")
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
