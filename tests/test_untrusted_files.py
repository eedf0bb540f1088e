"""Untrusted files, second pass: every reader checks what it read against what the file
(or its stage's sidecar) declares; short, long and inconsistent files are refused naming
the file. Meshes are real (VTK's sphere, TetGen tets, the bundled CT's masks through
the pipeline's own writers), then cut, extended or edited here."""
from __future__ import annotations

import gzip
import re

import numpy as np
import pytest
import SimpleITK as sitk

from vertebraflow import io
from vertebraflow.geometry import mesh
from vertebraflow.geometry.mesh import from_polydata
from vertebraflow.io.nifti import ImageFileError
from vertebraflow.io.ply import MeshFileError

from test_material import ball_tets


@pytest.fixture(scope="module")
def sphere():
    from vtkmodules.vtkFiltersSources import vtkSphereSource

    s = vtkSphereSource()
    s.SetRadius(10.0)
    s.SetThetaResolution(40)
    s.SetPhiResolution(30)
    s.Update()
    return from_polydata(s.GetOutput())


def stage_mesh(folder, name, v, f):
    """A mesh as a stage writes it: the PLY with normals and its summary sidecar."""
    io.write_ply(folder / f"{name}.ply", v, f, normals=mesh.vertex_normals(v, f))
    io.write_json(mesh.mesh_summary(v, f), folder / f"{name}.json")
    return folder / f"{name}.ply"


def ply_body(path):
    raw = path.read_bytes()
    return raw, raw.index(b"end_header\n") + len(b"end_header\n")


# --- PLY against its header --------------------------------------------------------------


def test_ply_round_trip_is_exact(tmp_path, sphere):
    v, f = sphere
    path = tmp_path / "s.ply"
    io.write_ply(path, v, f, normals=mesh.vertex_normals(v, f), point_data={"level": np.arange(len(v))})
    rv, rf = io.read_ply(path)
    assert np.array_equal(rv, v) and np.array_equal(rf, f)


def test_ply_cut_on_a_face_boundary_is_refused(tmp_path, sphere):
    """meshio reads such a file without a word (the faces are just missing)."""
    import meshio

    path = tmp_path / "mc.ply"
    io.write_ply(path, *sphere)
    raw, _ = ply_body(path)
    path.write_bytes(raw[:-100 * 13])  # 100 faces of uchar count + 3 int32
    assert len(meshio.read(path, file_format="ply").cells_dict["triangle"]) == len(sphere[1]) - 100
    with pytest.raises(MeshFileError, match=rf"{path}: truncated: the header declares {len(sphere[1])} face"):
        io.read_ply(path)


@pytest.mark.parametrize("edit,message", [
    (lambda raw, body: raw[:-7], "truncated"),                                       # inside a face
    (lambda raw, body: raw[:body + 100], "truncated: the header declares .* vertex"),  # inside the vertices
    (lambda raw, body: raw + b"\0" * 13, "13 byte\\(s\\) after the last element"),    # one face too many
    (lambda raw, body: raw.replace(b"element face", b"element fase"), "header has elements .*; expected 'vertex' and 'face'"),
    (lambda raw, body: raw.replace(b"property double z", b"property dbl z"), "header line 6 .* not valid PLY"),
    (lambda raw, body: b"PLY" + raw[3:], "not a PLY file"),
])
def test_ply_short_long_or_inconsistent_is_refused(tmp_path, sphere, edit, message):
    path = tmp_path / "m.ply"
    io.write_ply(path, *sphere)
    raw, body = ply_body(path)
    path.write_bytes(edit(raw, body))
    with pytest.raises(MeshFileError, match=f"{path}: {message}"):
        io.read_ply(path)


def test_ply_bad_faces_are_refused(tmp_path, sphere):
    v, f = sphere
    path = tmp_path / "m.ply"
    io.write_ply(path, v, f)
    raw, body = ply_body(path)
    face0 = body + len(v) * 24
    quad = bytearray(raw)
    quad[face0] = 4  # the first face's vertex count
    path.write_bytes(bytes(quad))
    with pytest.raises(MeshFileError, match="face 0 has 4 entries"):
        io.read_ply(path)
    io.write_ply(path, v, np.vstack([f, [[0, 1, len(v) + 5]]]))
    with pytest.raises(MeshFileError, match=rf"face indices span 0..{len(v) + 5}; the file has {len(v)} vertices"):
        io.read_ply(path)


def test_ascii_ply_is_checked_too(tmp_path):
    text = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 4\nproperty list uchar int vertex_indices\nend_header\n"
            "0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    path = tmp_path / "t.ply"
    path.write_text(text)
    v, f = io.read_ply(path)
    assert v.shape == (4, 3) and f.shape == (4, 3) and mesh.is_watertight(f)
    path.write_text(text.rsplit("3 1 2 3\n", 1)[0])
    with pytest.raises(MeshFileError, match="7 data line\\(s\\); the header declares 8"):
        io.read_ply(path)


# --- a mesh against its stage's sidecar --------------------------------------------------


def test_a_stage_mesh_is_checked_against_its_sidecar(tmp_path, sphere):
    v, f = sphere
    path = stage_mesh(tmp_path, "mc", v, f)
    assert io.read_ply(path)[1].shape == f.shape
    # a consistent file with 40 faces fewer: a hole its header cannot show
    io.write_ply(path, v, f[:-40])
    with pytest.raises(MeshFileError) as err:
        io.read_ply(path)
    msg = str(err.value)
    assert str(path) in msg and "mc.json" in msg and f"{len(f) - 40} faces, {len(f)} promised" in msg
    assert "not closed" in msg and "watertight promised" in msg
    # another closed mesh in its place
    other_v, other_f = ball_tets((0, 0, 0))
    from vertebraflow.geometry.tets import boundary_surface

    bv, bf = boundary_surface(other_v, other_f)
    io.write_ply(path, bv, bf)
    with pytest.raises(MeshFileError, match=rf"{len(bv)} vertices, {len(v)} promised"):
        io.read_ply(path)


def test_a_mesh_without_a_sidecar_is_checked_against_its_header_only(tmp_path, sphere):
    v, f = sphere
    io.write_ply(tmp_path / "L3.ply", v, f[:-40])
    io.write_json({"level": "L3"}, tmp_path / "L3.json")  # a JSON of another kind
    assert len(io.read_ply(tmp_path / "L3.ply")[1]) == len(f) - 40


# --- VTU against its piece and its sidecar -----------------------------------------------


@pytest.fixture(scope="module")
def tets():
    return ball_tets((0.0, 0.0, 0.0))


def test_vtu_round_trip_and_sidecar(tmp_path, tets):
    nodes, t = tets
    path = tmp_path / "cdt.vtu"
    io.write_vtu(path, nodes, t)
    io.write_json({"nodes": len(nodes), "tetrahedra": len(t), "inverted": 0}, tmp_path / "cdt.json")
    rn, rt = io.read_vtu(path)
    assert np.array_equal(rn, nodes) and np.array_equal(rt, t)
    io.write_vtu(path, nodes, t[:-10])
    with pytest.raises(MeshFileError, match=rf"cdt.vtu: not the mesh its stage wrote \(cdt.json beside it\): "
                                            rf"{len(t) - 10} tetrahedra, {len(t)} promised"):
        io.read_vtu(path)
    io.write_vtu(path, nodes, t[:, [1, 0, 2, 3]])  # every tet inverted
    with pytest.raises(MeshFileError, match=f"{len(t)} inverted or flat tetrahedra, none promised"):
        io.read_vtu(path)


@pytest.mark.parametrize("edit,message", [
    (lambda raw: raw[:-200], "does not end with </VTKFile>"),
    (lambda raw: raw[:len(raw) // 2], "does not end with </VTKFile>"),
    (lambda raw: raw + b"\0" * 64, "does not end with </VTKFile>"),
    (lambda raw: raw[:len(raw) // 2] + raw[-40:], "truncated inside its appended data"),  # the middle lost
    (lambda raw: raw[:300], "not a VTK XML unstructured grid|does not end"),
    # one cell fewer declared: VTK reads a consistent smaller grid, the arrays' stored sizes say otherwise
    (lambda raw: re.sub(rb'NumberOfCells="(\d+)"', lambda m: b'NumberOfCells="%d"' % (int(m.group(1)) - 1), raw),
     "array 'offsets' holds .* bytes; the piece's .* cells make"),
    (lambda raw: raw.replace(b"\n  </AppendedData>", b"junk\n  </AppendedData>"), "its appended data ends at byte"),
    (lambda raw: raw[:len(raw) // 3] + b"\xff" * 64 + raw[len(raw) // 3 + 64:], "VTK could not read it"),  # corrupt
])
def test_vtu_short_long_or_corrupt_is_refused(tmp_path, tets, edit, message):
    path = tmp_path / "t.vtu"
    io.write_vtu(path, *tets)
    path.write_bytes(edit(path.read_bytes()))
    with pytest.raises(MeshFileError, match=f"{path}: ({message})"):
        io.read_vtu(path)


# --- NIfTI against its dimensions; JSON --------------------------------------------------


@pytest.fixture(scope="module")
def volume(tmp_path_factory):
    img = sitk.GetImageFromArray(np.arange(24 * 20 * 16, dtype=np.int16).reshape(16, 20, 24))
    img.SetSpacing((0.7, 0.7, 1.5))
    path = tmp_path_factory.mktemp("nii") / "volume.nii.gz"
    io.write_image(img, path)
    return path


@pytest.mark.parametrize("edit,message", [
    (lambda gz, raw: gz[:len(gz) // 2], "broken gzip stream"),
    (lambda gz, raw: gzip.compress(raw[:-100]), "truncated: the header declares 24x20x16 voxels of 16 bits"),
    (lambda gz, raw: gzip.compress(raw + b"\0" * 100), "longer than declared"),
    (lambda gz, raw: gz + b"trailing", "broken gzip stream"),
    (lambda gz, raw: gzip.compress(b"\0" * 400), "not a NIfTI file"),
])
def test_nifti_short_long_or_corrupt_is_refused(tmp_path, volume, edit, message):
    """ITK reads every one of these without an error (missing voxels come back as zeros)."""
    gz = volume.read_bytes()
    path = tmp_path / "volume.nii.gz"
    path.write_bytes(edit(gz, gzip.decompress(gz)))
    if "NIfTI file" not in message:
        sitk.ReadImage(str(path))  # what the readers trusted
    with pytest.raises(ImageFileError, match=f"{path}: {message}"):
        io.read_image(path)


def test_nifti_uncompressed_is_checked(tmp_path, volume):
    raw = gzip.decompress(volume.read_bytes())
    path = tmp_path / "v.nii"
    path.write_bytes(raw)
    assert io.read_image(path).GetSize() == (24, 20, 16)
    path.write_bytes(raw[:-1])
    with pytest.raises(ImageFileError, match="truncated"):
        io.read_image(path)


def test_truncated_json_names_the_file(tmp_path):
    path = tmp_path / "mc.json"
    io.write_json({"faces": 10, "vertices": 7}, path)
    path.write_text(path.read_text()[:-5])
    with pytest.raises(ValueError, match=f"{path}: not valid JSON"):
        io.read_json(path)


def test_subject_table_columns_are_checked(tmp_path):
    """The cohort tables are joined from the batches' tables, each checked first."""
    from vertebraflow.stages.cohort import INDEX_COLUMNS, STATUS_COLUMNS, cohort_tables
    from vertebraflow.stages.personalise import DEFORMATION_COLUMNS

    status, indices = tmp_path / "status.tsv", tmp_path / "indices.tsv"
    io.write_rows_tsv([], STATUS_COLUMNS, status)
    io.write_rows_tsv([], INDEX_COLUMNS + ["warnings"], indices)
    good = tmp_path / "a.tsv"
    io.write_rows_tsv([{c: 1 for c in DEFORMATION_COLUMNS}], DEFORMATION_COLUMNS, good)

    def join(table):
        cohort_tables([status], [good, table], [indices], status=tmp_path / "s.tsv",
                      deformation=tmp_path / "d.tsv", indices=tmp_path / "i.tsv")

    short = tmp_path / "b.tsv"
    short.write_text(good.read_text().replace("\tprealign", "", 1))
    with pytest.raises(ValueError, match=f"{short}: .*header lacks column\\(s\\) \\['prealign'\\]"):
        join(short)
    cut = tmp_path / "c.tsv"
    cut.write_text(good.read_text().rstrip("\n").rsplit("\t", 1)[0])  # cut inside the last row
    with pytest.raises(ValueError, match=f"{cut}: row 2 has {len(DEFORMATION_COLUMNS) - 1} cells"):
        join(cut)