"""Decimation of a ~150k-face vertebra surface: VTK pre-decimation + MeshLab vs MeshLab alone.

Builds the same surface as tests/test_decimate.py's ``l3_fine`` fixture (L3 of the
bundled CT labels, nearest-neighbour resampled to 0.5 mm, Gaussian-smoothed and
re-thresholded, marching cubes: ~150k faces), plus any ``--ply`` files (e.g. the
workflow's ``mc.ply``), and runs
:func:`vertebraflow.decimate.decimate` twice on each: with the default two-stage path
(``vtkDecimatePro`` to ~10k faces, then MeshLab's quadric collapse) and with
``pre_decimate=False`` (MeshLab alone, the previous path). Prints median wall and CPU
seconds over ``--repeat`` runs (whole function, including input cleaning and the
topology checks), the attempt that passed, vertex/face counts, genus and the
symmetric Hausdorff error (``mesh.hausdorff``) against the full surface. Timings are
printed, never asserted.

    .venv/bin/python benchmarks/bench_decimate.py [--repeat 5] [--target 500] [--ply a.ply b.ply]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
sys.path.insert(0, str(REPO / "tests"))

from vertebraflow import decimate as dec  # noqa: E402
from vertebraflow import io, mesh  # noqa: E402


def l3_fine():
    from test_decimate import label_mask, smooth_resample
    from vertebraflow import surface

    return surface.marching_cubes(smooth_resample(label_mask()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--target", type=int, default=dec.DEFAULT_TARGET_VERTICES)
    ap.add_argument("--ply", nargs="*", type=Path, default=[])
    a = ap.parse_args(argv)
    inputs = [("L3 0.5 mm (test l3_fine)", l3_fine())] + [(p.parent.name + "/" + p.name, io.read_ply(p)) for p in a.ply]
    hdr = (f"{'input':28} {'faces':>7} {'path':28} {'wall s':>6} {'cpu s':>6} {'verts':>5} {'faces':>5} "
           f"{'genus':>5} {'closed':>6} {'H max':>6} {'H mean':>6}")
    print(hdr)
    print("-" * len(hdr))
    for name, (v, f) in inputs:
        for label, kw in (("vtk pre-decimation + meshlab", {}), ("meshlab only (old)", {"pre_decimate": False})):
            wall, cpu = [], []
            for _ in range(a.repeat):
                t0, c0 = time.perf_counter(), time.process_time()
                vd, fd, info = dec.decimate(v, f, a.target, return_info=True, **kw)
                wall.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
            t = mesh.topology(vd, fd)
            closed = mesh.is_closed_manifold(vd, fd)
            h = dec.decimation_error((v, f), (vd, fd))
            print(f"{name:28} {len(f):7d} {label:28} {statistics.median(wall):6.2f} {statistics.median(cpu):6.2f} "
                  f"{len(vd):5d} {len(fd):5d} {t['genus']:5d} {str(closed):6} {h['max']:6.3f} {h['mean']:6.3f}"
                  f"   [{info['attempt']}]", flush=True)


if __name__ == "__main__":
    main()
