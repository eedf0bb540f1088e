"""Spine assembly: level order, stacking, .vtm, PNG (the indices: tests/test_indices.py)."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from vertebraflow.anatomy import LEVELS, level_order
from vertebraflow.spine.model import level_label_map, read_multiblock, stack, write_multiblock

# ------------------------------------------------------------------ synthetic anatomical spine
#: Six control points in a vertebra's own frame (mm; lateral=left, posterior, superior)
#: about the body centre: end plate centres 24 mm apart, pedicles +-15 mm lateral and
#: 16 mm behind, 14 mm tall.
LOCAL = {
    "endplate_superior_center": np.array([0.0, 0.0, 12.0]),
    "endplate_inferior_center": np.array([0.0, 0.0, -12.0]),
    "left_pedicle_superior": np.array([15.0, 16.0, 9.0]),
    "left_pedicle_inferior": np.array([15.0, 16.0, -5.0]),
    "right_pedicle_superior": np.array([-15.0, 16.0, 9.0]),
    "right_pedicle_inferior": np.array([-15.0, 16.0, -5.0]),
}
LUMBAR = ("L1", "L2", "L3", "L4", "L5")
SPACING_MM = 35.0


def rot_x(deg):   # about +x (lateral): raises the back of the end plate (sagittal tilt +deg)
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def rot_frontal(deg):   # raises the patient's left side (frontal tilt +deg)
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])


def rot_z(deg):   # about +z (superior): axial rotation +deg
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def pose(frontal=0.0, sagittal=0.0, axial=0.0):
    return rot_z(axial) @ rot_frontal(frontal) @ rot_x(sagittal)


def place(R, centre):
    return {n: R @ p + centre for n, p in LOCAL.items()}


def body_mesh(R, centre, res=20):
    """Ellipsoidal vertebral body 40 x 30 x 24 mm in the level's pose."""
    from vtkmodules.vtkFiltersSources import vtkSphereSource

    from vertebraflow.geometry.mesh import from_polydata

    src = vtkSphereSource()
    src.SetRadius(1.0)
    src.SetThetaResolution(res)
    src.SetPhiResolution(res)
    src.Update()
    v, f = from_polydata(src.GetOutput())
    return (v * [20.0, 15.0, 12.0]) @ R.T + centre, f


def synthetic_spine(levels=LUMBAR, frontal=None, sagittal=None, axial=None, spacing=SPACING_MM,
                    lordotic_offset_mm=8.0):
    """``(landmarks_by_level, poses)``: levels 35 mm apart on a lordotic (anteriorly convex) curve.

    Defaults give a realistic lumbar spine: natural frontal tilts of a few degrees,
    axial rotations of a few degrees and end plates sloping from -8 (L1) to +25 deg (L5).
    """
    n = len(levels)
    frontal = [3.0, -2.0, 1.5, -4.0, 2.5][:n] if frontal is None else frontal
    sagittal = list(np.linspace(-8.0, 25.0, n)) if sagittal is None else sagittal
    axial = [2.0, -3.0, 4.0, 1.0, -2.0][:n] if axial is None else axial
    lms, poses = {}, {}
    for i, lv in enumerate(levels):
        R = pose(frontal[i], sagittal[i], axial[i])
        c = np.array([1.0 * i, -lordotic_offset_mm * np.sin(np.pi * i / max(n - 1, 1)), -spacing * i])
        lms[lv], poses[lv] = place(R, c), (R, c)
    return lms, poses


def mirror(landmarks_by_level):
    """The patient's mirror image: x -> -x, and left/right landmark names swapped."""
    out = {}
    for lv, lm in landmarks_by_level.items():
        m = {}
        for n, p in lm.items():
            swapped = n.replace("left", "@").replace("right", "left").replace("@", "right")
            m[swapped] = np.asarray(p) * [-1.0, 1.0, 1.0]
        out[lv] = m
    return out


# ------------------------------------------------------------------ levels
def test_level_order_is_anatomical():
    assert [level_order(n) for n in ("C1", "C7", "T1", "T12", "L1", "L5", "S1")] == [0, 6, 7, 18, 19, 23, 24]
    assert level_order("vertebrae_L3") == level_order("l3") == 21
    assert sorted(["S1", "L5", "T12", "L1", "C2", "T3"], key=level_order) == ["C2", "T3", "T12", "L1", "L5", "S1"]
    assert len(LEVELS) == 25 and [level_order(n) for n in LEVELS] == list(range(25))
    for bad in ("L6", "T13", "C0", "X1", "", "L"):
        with pytest.raises(ValueError):
            level_order(bad)


# ------------------------------------------------------------------ stacking and files
@pytest.fixture(scope="module")
def meshes():
    _, poses = synthetic_spine()
    res = {"L1": 14, "L2": 16, "L3": 18, "L4": 20, "L5": 22}      # different sizes per level
    return {lv: body_mesh(*poses[lv], res=res[lv]) for lv in ("L3", "L1", "L5", "L2", "L4")}


def test_stack_labels_count_each_level(meshes):
    v, f, label = stack(meshes)
    assert len(v) == len(label) == sum(len(m[0]) for m in meshes.values())
    assert len(f) == sum(len(m[1]) for m in meshes.values())
    mapping = level_label_map(meshes)
    assert list(mapping) == list(LUMBAR) and mapping["L1"] == 19 and mapping["L5"] == 23
    json.dumps(mapping)
    for lv, (mv, mf) in meshes.items():
        sel = label == mapping[lv]
        assert sel.sum() == len(mv)
        np.testing.assert_array_equal(v[sel], mv)
        # the level's faces use that level's vertices only, same triangles
        lf = f[np.all(sel[f], axis=1)]
        assert len(lf) == len(mf)
        np.testing.assert_array_equal(v[lf], mv[mf])
    assert np.all(np.diff(label) >= 0)            # anatomical order


def test_write_multiblock_reads_back(tmp_path, meshes):
    from vtkmodules.vtkCommonDataModel import vtkCompositeDataSet
    from vtkmodules.vtkIOXML import vtkXMLMultiBlockDataReader

    out = write_multiblock(tmp_path / "spine.vtm", meshes)
    assert out.is_file() and (tmp_path / "spine").is_dir()
    assert sorted(os.listdir(tmp_path)) == ["spine", "spine.vtm"]     # no temporary left
    reader = vtkXMLMultiBlockDataReader()
    reader.SetFileName(str(out))
    reader.Update()
    mb = reader.GetOutput()
    assert mb.GetNumberOfBlocks() == 5
    names = [mb.GetMetaData(i).Get(vtkCompositeDataSet.NAME()) for i in range(5)]
    assert names == list(LUMBAR)
    for i, lv in enumerate(LUMBAR):
        block = mb.GetBlock(i)
        assert block.GetNumberOfPoints() == len(meshes[lv][0])
        assert block.GetNumberOfCells() == len(meshes[lv][1])
        assert block.GetPointData().GetArray("level").GetValue(0) == level_order(lv)
    back = read_multiblock(out)
    for lv in LUMBAR:
        np.testing.assert_allclose(back[lv][0], meshes[lv][0], atol=1e-5)
        np.testing.assert_array_equal(back[lv][1], meshes[lv][1])
    # rewriting with fewer levels replaces the pieces (no stale blocks)
    write_multiblock(out, {lv: meshes[lv] for lv in ("L2", "L3")})
    assert list(read_multiblock(out)) == ["L2", "L3"]
    assert len(os.listdir(tmp_path / "spine")) == 2
    assert sorted(os.listdir(tmp_path)) == ["spine", "spine.vtm"]


def test_write_multiblock_failure_leaves_nothing(tmp_path, meshes, monkeypatch):
    import vertebraflow.spine.model as spine

    def broken(path):
        raise OSError("simulated read-back failure")

    monkeypatch.setattr(spine, "read_multiblock", broken)
    with pytest.raises(OSError, match="simulated"):
        write_multiblock(tmp_path / "spine.vtm", meshes)
    assert os.listdir(tmp_path) == []
    with pytest.raises(ValueError):
        write_multiblock(tmp_path / "spine.vtp", meshes)


def test_render_png_is_written_and_not_blank(tmp_path, meshes):
    from PIL import Image

    from vertebraflow.views.render import render_spine

    lms, _ = synthetic_spine()
    out = render_spine(meshes, tmp_path / "spine.png", title="synthetic", landmarks_by_level=lms)
    assert out.is_file() and sorted(os.listdir(tmp_path)) == ["spine.png"]
    img = np.asarray(Image.open(out).convert("RGB"), dtype=np.float64) / 255
    assert img.shape[0] > 300 and img.shape[1] > 600
    warm = (img[..., 0] - img[..., 2]) > 0.1   # the vertebrae and points, not the blue background
    h, w = warm.shape
    for third in (warm[:, : w // 3], warm[:, w // 3: 2 * w // 3]):   # anterior and lateral views both drawn
        assert third.mean() > 0.02
