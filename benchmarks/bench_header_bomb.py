"""Peak memory of reading a DICOM "header bomb" (issue 12).

Builds a folder of three bundled lumbar slices in which the middle one is replaced by a
deflate-compressed file (transfer syntax 1.2.840.10008.1.2.1.99) whose header declares
40000 x 40000 16-bit pixels and whose deflated Pixel Data really holds 3.2 GB of zeros:
about 3 MB on disk (``tests/dicom_variants.write_header_bomb``).

Each case runs in a fresh Python process; its peak RSS is that process's own high-water
mark (``VmHWM`` of ``/proc/self/status``, printed by the process itself: ``ru_maxrss``
would also count the pages of the parent it was forked from):

- ``pydicom header pass``: ``pydicom.dcmread(stop_before_pixels=True)`` on the bomb, what
  ingest's header pass did before (pydicom inflates a deflated dataset whole);
- ``read_series``: ``vertebraflow.io.dicom.read_series`` on the folder (refuses the file on
  its declared size after a bounded header read);
- ``read_series, bundled lumbar``: the same call on the real 112-slice series, the baseline.

Prints a table; timings and memory are printed, never asserted.

    .venv/bin/python benchmarks/bench_header_bomb.py [--rows 40000] [--skip-pydicom] [--tmp DIR]
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
LUMBAR = REPO / "data" / "ct" / "lumbar_ct_dicom"
from conftest import INGEST  # noqa: E402  (the workflow's ingest keywords, written into each case's script)

HWM = "\nimport re\nprint('VmHWM', re.search(r'VmHWM:\\s+(\\d+)', open('/proc/self/status').read()).group(1))"
CASES = {
    "pydicom header pass": "import pydicom, sys; pydicom.dcmread(sys.argv[1] + '/IM0002.dcm', stop_before_pixels=True)",
    "read_series": ("import sys\nfrom vertebraflow.io.dicom import DicomError, read_series\n"
                    f"try:\n    read_series(sys.argv[1], **{INGEST!r})\nexcept DicomError as exc:\n    print(exc)"),
    "read_series, bundled lumbar": f"from vertebraflow.io.dicom import read_series; read_series({str(LUMBAR)!r}, **{INGEST!r})",
}


def run(code, folder):
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code + HWM, str(folder)], capture_output=True, text=True, cwd=REPO)
    seconds = time.perf_counter() - t0
    status, err = proc.returncode, proc.stderr
    lines = proc.stdout.strip().splitlines()
    hwm = [line for line in lines if line.startswith("VmHWM ")]
    peak = int(hwm[0].split()[1]) / 1024 if hwm else float("nan")
    out = "\n".join(line for line in lines if not line.startswith("VmHWM "))
    result = "refused: " + out.strip().split(": ", 1)[-1][:90] if out.strip() else (
        "ok" if status == 0 else f"exit {status}: " + err.strip().splitlines()[-1][:80])
    return seconds, peak, result


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rows", type=int, default=40000, help="declared Rows = Columns of the bomb")
    parser.add_argument("--skip-pydicom", action="store_true", help="skip the plain pydicom pass (needs ~6.4 GB)")
    parser.add_argument("--tmp", type=Path, default=None)
    args = parser.parse_args()
    from dicom_variants import write_header_bomb

    tmp = Path(tempfile.mkdtemp(prefix="bench_bomb_", dir=args.tmp))
    try:
        folder = tmp / "series"
        folder.mkdir()
        for name in ("IM0001.dcm", "IM0002.dcm", "IM0003.dcm"):
            shutil.copy(LUMBAR / name, folder / name)
        t0 = time.perf_counter()
        bomb = write_header_bomb(LUMBAR / "IM0002.dcm", folder / "IM0002.dcm", rows=args.rows, cols=args.rows)
        print(f"bomb: {args.rows}x{args.rows}x16 bit declared ({args.rows ** 2 * 2 / 1e9:.1f} GB inflated), "
              f"{bomb.stat().st_size / 1e6:.1f} MB on disk, written in {time.perf_counter() - t0:.1f} s; "
              f"load {os.getloadavg()[0]:.1f}")
        print(f"{'case':<30} {'seconds':>8} {'peak MiB':>9}  result")
        for name, code in CASES.items():
            if name == "pydicom header pass" and args.skip_pydicom:
                continue
            seconds, peak, result = run(code, folder)
            print(f"{name:<30} {seconds:8.2f} {peak:9.0f}  {result}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
