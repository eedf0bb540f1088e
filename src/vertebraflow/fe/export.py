"""Finite-element export: Abaqus ``.inp``, Gmsh ``.msh`` and FEBio ``.feb``.

A model is one or more parts (a vertebra each; later also intervertebral discs) that
share nothing: their nodes are concatenated in order (node ``i`` of part ``p`` is
global node ``offset_p + i``, numbered from 1 in the files) and each part is an
element set named after it. Elements are ordered by part, then by material, so every
(part, material) pair is one contiguous block, which FEBio needs (one ``<Elements>``
block and one ``<SolidDomain>`` per pair) and which keeps element numbers equal in the
three files.

Bone parts carry a modulus and density per element (:mod:`vertebraflow.fe.material`);
each part's elements are binned into its own materials
(:func:`~vertebraflow.fe.material.bin_materials`), named ``{part}_bone_{k}``, so a
vertebra's materials are the same in its own file and in a spine's (a part may bring its
binning, ``FEPart.bins``, e.g. the one made on its standard geometry). A part may instead
name a fixed material (``FEPart.material``, e.g. a disc's), which is written as it is and
never binned with bone.

Named regions (``FEModel.node_sets``, ``element_sets``, ``surfaces``: 0-based global
indices; a surface is ``(elements, opposite vertices)``, the face opposite a vertex) and
comment lines (``FEModel.notes``, e.g. a vertebra's axes) are written to the Abaqus and
FEBio files (:mod:`vertebraflow.fe.regions` makes them).

Units: mm, N, MPa, s and tonne/mm^3 (1 g/cm^3 = 1e-9 tonne/mm^3), the consistent set
for models in mm; coordinates are patient mm (LPS), as every mesh of the workflow.
The units are stated in each file's header (``*HEADING`` of the ``.inp``, the
first comment of the ``.feb``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from vertebraflow.fe.abaqus_text import mesh_text, rows_text
from vertebraflow.fe.material import bin_materials
from vertebraflow.fe.regions import FACE_NUMBER
from vertebraflow.geometry.tets import _TET_FACES, tet_volumes
from vertebraflow.io import atomic_output, write_rows_tsv

#: g/cm^3 -> tonne/mm^3
DENSITY_TO_TONNE_MM3 = 1e-9
#: stated in every file's header
UNITS = "units: mm, N, MPa, s, tonne/mm^3; coordinates patient mm (LPS: +x left, +y posterior, +z superior)"


class FEExportError(ValueError):
    """A part that cannot be exported (bad arrays, duplicate names, missing material)."""


@dataclass
class FEPart:
    """One part: nodes (N, 3) mm, positively oriented tets (K, 4), and its material.

    Either per-element ``modulus_mpa`` and ``density_g_cm3`` (K,) for bone, binned with
    the other bone parts, or ``material`` = ``{"name", "modulus_mpa", "density_g_cm3",
    "poisson_ratio"}`` for a part with one fixed material (e.g. a disc).
    """

    name: str
    nodes: np.ndarray
    tets: np.ndarray
    modulus_mpa: np.ndarray | None = None
    density_g_cm3: np.ndarray | None = None
    material: dict | None = None
    bins: tuple | None = None  # (material index (K,), table) of bin_materials, instead of binning here


@dataclass
class FEModel:
    """Assembled model: global nodes/tets (0-based), per element its part and material."""

    nodes: np.ndarray
    tets: np.ndarray
    part_names: list
    element_part: np.ndarray
    element_material: np.ndarray
    materials: list  # dicts: name, modulus_mpa, density_g_cm3, poisson_ratio, elements, ...
    source_element: np.ndarray  # each element's index in its part's tets
    node_offsets: list = field(default_factory=list)
    node_sets: dict = field(default_factory=dict)     # name -> (n,) global node indices
    element_sets: dict = field(default_factory=dict)  # name -> (n,) global element indices
    surfaces: dict = field(default_factory=dict)      # name -> (elements (n,), opposite vertex (n,))
    notes: list = field(default_factory=list)         # comment lines for the files' headers

    def element_index(self, name, source):
        """Global element indices of a part's elements ``source`` (indices into its tets)."""
        part = self.part_names.index(name)
        sel = np.flatnonzero(self.element_part == part)
        where = np.empty(len(sel), dtype=np.int64)
        where[self.source_element[sel]] = sel
        return where[np.asarray(source, dtype=np.int64)]

    def part_elements(self, name):
        return np.flatnonzero(self.element_part == self.part_names.index(name))

    def part_nodes(self, name):
        i = self.part_names.index(name)
        return np.arange(self.node_offsets[i], self.node_offsets[i + 1])


def assemble(parts, *, n_bins, spacing, poisson_ratio) -> FEModel:
    """Concatenate parts into one model and bin the bone elements into materials (``n_bins``, ``spacing``,
    ``poisson_ratio``: config ``material.bins``, ``bin_spacing``, ``poisson_ratio``)."""
    parts = list(parts)
    if not parts:
        raise FEExportError("no parts to export")
    names = [p.name for p in parts]
    if len(set(names)) != len(names):
        raise FEExportError(f"part names must be unique, got {names}")
    nodes, tets, part_of, src, offsets, off = [], [], [], [], [0], 0
    for i, p in enumerate(parts):
        n = np.asarray(p.nodes, dtype=np.float64)
        t = np.asarray(p.tets, dtype=np.int64)
        if n.ndim != 2 or n.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 4 or len(t) == 0:
            raise FEExportError(f"part {p.name}: nodes {n.shape} / tets {t.shape}, expected (N, 3) / (K>0, 4)")
        if t.min() < 0 or t.max() >= len(n):
            raise FEExportError(f"part {p.name}: tet index out of range [0, {len(n)})")
        if p.material is None and (p.modulus_mpa is None or p.density_g_cm3 is None
                                   or len(p.modulus_mpa) != len(t) or len(p.density_g_cm3) != len(t)):
            raise FEExportError(f"part {p.name}: needs modulus_mpa and density_g_cm3 per tet ({len(t)}) "
                                "or a fixed material")
        nodes.append(n)
        tets.append(t + off)
        part_of.append(np.full(len(t), i, dtype=np.int64))
        src.append(np.arange(len(t), dtype=np.int64))
        off += len(n)
        offsets.append(off)
    nodes, tets, part_of, src = (np.concatenate(a) for a in (nodes, tets, part_of, src))

    mat = np.full(len(tets), -1, dtype=np.int64)
    materials = []
    for i, p in enumerate(parts):
        if p.material is not None:
            continue
        sel = part_of == i
        if p.bins is not None:
            idx, table = np.asarray(p.bins[0], dtype=np.int64), p.bins[1]
            if len(idx) != int(sel.sum()) or idx.min() < 0 or idx.max() >= len(table):
                raise FEExportError(f"part {p.name}: its bins index {len(idx)} elements into {len(table)} "
                                    f"materials, expected {int(sel.sum())} indices in range")
        else:
            idx, table = bin_materials(p.modulus_mpa, p.density_g_cm3, tet_volumes(nodes, tets[sel]),
                                       n_bins=n_bins, spacing=spacing)
        mat[sel] = len(materials) + idx
        width = max(3, len(str(len(table))))
        for k, row in enumerate(table, start=1):
            materials.append({"name": f"{p.name}_bone_{k:0{width}d}", "poisson_ratio": float(poisson_ratio), **row})
    for i, p in enumerate(parts):
        if p.material is not None:
            m = dict(p.material)
            for key in ("name", "modulus_mpa", "density_g_cm3", "poisson_ratio"):
                if key not in m:
                    raise FEExportError(f"part {p.name}: fixed material lacks {key!r}")
            existing = [j for j, q in enumerate(materials) if q["name"] == m["name"]]
            if existing:
                j = existing[0]
            else:
                j = len(materials)
                materials.append({**m, "elements": 0, "volume_mm3": 0.0})
            sel = part_of == i
            mat[sel] = j
            materials[j]["elements"] += int(sel.sum())
            materials[j]["volume_mm3"] += float(tet_volumes(nodes, tets[sel]).sum())
    order = np.lexsort((src, mat, part_of))  # by part, then material, then the part's own order
    return FEModel(nodes=nodes, tets=tets[order], part_names=names, element_part=part_of[order],
                   element_material=mat[order], materials=materials, source_element=src[order],
                   node_offsets=offsets)


# ------------------------------------------------------------------ writers
def _blocks(model):
    """(part index, material index, first element, end element) of each contiguous block."""
    key = model.element_part * (len(model.materials) + 1) + model.element_material
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    ends = np.r_[starts[1:], len(key)]
    return [(int(model.element_part[s]), int(model.element_material[s]), int(s), int(e))
            for s, e in zip(starts, ends)]


def _fmt(x):
    return f"{x:.12g}"


def abaqus_regions(model: FEModel):
    """``*SURFACE`` lines of the model's surfaces (element-face: ``element, S1..S4``)."""
    lines = []
    for name, (elements, opposite) in model.surfaces.items():
        lines.append(f"*SURFACE, NAME={name}, TYPE=ELEMENT")
        lines += [f"{e + 1}, S{f}" for e, f in zip(np.asarray(elements).tolist(), FACE_NUMBER[opposite].tolist())]
    return lines


def _range(ids):
    """``(first, last)`` 1-based ids of a non-empty run of consecutive 0-based indices, else None."""
    ids = np.asarray(ids)
    if len(ids) == 0 or ids[-1] - ids[0] != len(ids) - 1 or not np.all(np.diff(ids) == 1):
        return None
    return int(ids[0]) + 1, int(ids[-1]) + 1


def write_abaqus(model: FEModel, path, heading="vertebraflow", step=None):
    """Abaqus input: nodes, C3D4 elements (C3D10 if the tets have 10 nodes), an ELSET
    and NSET per part and region, the surfaces, *MATERIAL (elastic, density) and *SOLID
    SECTION per material (the mesh and sets as meshio writes them,
    :mod:`vertebraflow.fe.abaqus_text`; the other keywords, which meshio does not know,
    are appended), then ``step`` (lines, e.g. a load case)."""
    # parts and materials are contiguous blocks of elements (and parts of nodes): GENERATE ranges
    # (CalculiX, Abaqus and meshio read them) instead of every id twice, a quarter of the file
    elsets = {name: model.part_elements(name) for name in model.part_names}
    elsets |= {m["name"]: np.flatnonzero(model.element_material == j) for j, m in enumerate(model.materials)}
    nsets = {f"{name}_nodes": model.part_nodes(name) for name in model.part_names}
    cell_sets = {name: ids for name, ids in elsets.items() if _range(ids) is None}
    cell_sets.update({name: np.asarray(e) for name, e in model.element_sets.items()})
    point_sets = {name: ids for name, ids in nsets.items() if _range(ids) is None}
    point_sets.update({name: np.asarray(n) for name, n in model.node_sets.items()})
    cell_type = "tetra10" if model.tets.shape[1] == 10 else "tetra"
    lines = []
    for keyword, sets in (("ELSET", elsets), ("NSET", nsets)):
        for name, ids in sets.items():
            if _range(ids) is not None:
                lines += [f"*{keyword}, {keyword}={name}, GENERATE", "{}, {}, 1".format(*_range(ids))]
    lines += abaqus_regions(model)
    for m in model.materials:
        lines += [f"*SOLID SECTION, ELSET={m['name']}, MATERIAL={m['name']}", ",",
                  f"*MATERIAL, NAME={m['name']}", "*ELASTIC",
                  f"{_fmt(m['modulus_mpa'])}, {_fmt(m['poisson_ratio'])}",
                  "*DENSITY", _fmt(m["density_g_cm3"] * DENSITY_TO_TONNE_MM3)]
    lines += list(step or [])
    header = "\n".join([f"*HEADING\n{heading}", f"** {UNITS}"] + [f"** {n}" for n in model.notes])
    text = mesh_text(model.nodes, model.tets, cell_type, cell_sets, point_sets)
    text = text.replace("*HEADING\nAbaqus DataFile Version 6.14", header, 1)
    with atomic_output(path) as tmp:
        Path(tmp).write_text(text.rstrip("\n") + "\n" + "\n".join(lines) + "\n")


def write_gmsh(model: FEModel, path):
    """Gmsh MSH 2.2 (binary): physical group = part (named), elementary entity = material
    number (1-based, the row of ``materials.tsv``), element data ``modulus_mpa``,
    ``density_g_cm3`` and ``source_element``.

    MSH 2.2 rather than meshio's default 4.1: meshio writes 4.1 without the $Entities
    section that ties elements to physical groups, and its ASCII element data is
    unreadable with NumPy 2 (checked with meshio 5.3.5).
    """
    import meshio  # lazily: ~0.1 s, and spine.discs loads this module for FEPart alone

    e = np.array([m["modulus_mpa"] for m in model.materials])[model.element_material]
    rho = np.array([m["density_g_cm3"] for m in model.materials])[model.element_material]
    mesh = meshio.Mesh(
        model.nodes, [("tetra", model.tets)],
        cell_data={"gmsh:physical": [(model.element_part + 1).astype(np.int32)],
                   "gmsh:geometrical": [(model.element_material + 1).astype(np.int32)],
                   "modulus_mpa": [e], "density_g_cm3": [rho],
                   "source_element": [model.source_element.astype(np.float64)]},
        field_data={name: np.array([i + 1, 3]) for i, name in enumerate(model.part_names)},
    )
    with atomic_output(path) as tmp:
        meshio.write(tmp, mesh, file_format="gmsh22", binary=True)


def _block_name(model, part, mat):
    p, m = model.part_names[part], model.materials[mat]["name"]
    return m if m.startswith(p + "_") else f"{p}_{m}"


def write_febio(model: FEModel, path, time_steps=10, step_size=0.1, boundary=None, output=None):
    """FEBio 4.0 input (``febio_spec version="4.0"``, structure of the FEBio 4 manual):
    Module, Control (a static step), Material (``isotropic elastic`` per material),
    Mesh (Nodes, one tet4 ``Elements`` block per part and material, an ``ElementSet``
    and a ``NodeSet`` per part and region, a ``Surface`` of outward ``tri3`` per
    surface), MeshDomains (a ``SolidDomain`` per block), then ``boundary`` (lines:
    Boundary, LoadData sections of a load case, if any) and Output (``output`` lines, or
    a plot file of displacement and stress). Written as text (a few hundred thousand
    elements), checked by parsing in the tests."""
    out = ['<?xml version="1.0" encoding="ISO-8859-1"?>',
           '<febio_spec version="4.0">',
           f"  <!-- vertebraflow; {UNITS} -->"]
    out += [f"  <!-- {n} -->" for n in model.notes]
    out += [
           '  <Module type="solid"/>',
           "  <Control>", "    <analysis>STATIC</analysis>", f"    <time_steps>{int(time_steps)}</time_steps>",
           f"    <step_size>{_fmt(step_size)}</step_size>", '    <solver type="solid"/>', "  </Control>",
           "  <Material>"]
    for j, m in enumerate(model.materials, start=1):
        out += [f'    <material id="{j}" name={quoteattr(m["name"])} type="isotropic elastic">',
                f"      <density>{_fmt(m['density_g_cm3'] * DENSITY_TO_TONNE_MM3)}</density>",
                f"      <E>{_fmt(m['modulus_mpa'])}</E>", f"      <v>{_fmt(m['poisson_ratio'])}</v>",
                "    </material>"]
    out += ["  </Material>", "  <Mesh>", '    <Nodes name="nodes">']
    # nodes and elements as one %-format each (the text of _fmt's f"{x:.12g}" per value, in C)
    numbered = np.column_stack([np.arange(1, len(model.nodes) + 1), model.nodes]).astype(object)
    numbered[:, 0] = numbered[:, 0].astype(int)
    out.append(rows_text('      <node id="%d">%.12g,%.12g,%.12g</node>\n', numbered).rstrip("\n"))
    out.append("    </Nodes>")
    domains = []
    tets1 = model.tets + 1
    for part, mat, s, e in _blocks(model):
        name = _block_name(model, part, mat)
        domains.append((name, model.materials[mat]["name"]))
        out.append(f'    <Elements type="tet4" name={quoteattr(name)}>')
        out.append(rows_text('      <elem id="%d">%d,%d,%d,%d</elem>\n',
                             np.column_stack([np.arange(s + 1, e + 1), tets1[s:e]])).rstrip("\n"))
        out.append("    </Elements>")
    for name in model.part_names:
        out.append(f"    <ElementSet name={quoteattr(name)}>{','.join(map(str, model.part_elements(name) + 1))}"
                   "</ElementSet>")
        out.append(f"    <NodeSet name={quoteattr(name + '_nodes')}>"
                   f"{','.join(map(str, model.part_nodes(name) + 1))}</NodeSet>")
    for name, e in model.element_sets.items():
        out.append(f"    <ElementSet name={quoteattr(name)}>{','.join(map(str, np.asarray(e) + 1))}</ElementSet>")
    for name, n in model.node_sets.items():
        out.append(f"    <NodeSet name={quoteattr(name)}>{','.join(map(str, np.asarray(n) + 1))}</NodeSet>")
    for name, (elements, opposite) in model.surfaces.items():
        tri = model.tets[np.asarray(elements)[:, None], _TET_FACES[np.asarray(opposite)]] + 1
        out.append(f"    <Surface name={quoteattr(name)}>")
        out += [f'      <tri3 id="{k}">{a},{b},{c}</tri3>' for k, (a, b, c) in enumerate(tri.tolist(), start=1)]
        out.append("    </Surface>")
    out += ["  </Mesh>", "  <MeshDomains>"]
    out += [f"    <SolidDomain name={quoteattr(n)} mat={quoteattr(m)}/>" for n, m in domains]
    out += ["  </MeshDomains>"] + list(boundary or [])
    out += ["  <Output>"] + list(output or ['    <plotfile type="febio">', '      <var type="displacement"/>',
                                            '      <var type="stress"/>', "    </plotfile>"])
    out += ["  </Output>", "</febio_spec>"]
    with atomic_output(path) as tmp:
        Path(tmp).write_text("\n".join(out) + "\n", encoding="ISO-8859-1")


MATERIAL_COLUMNS = ["material", "number", "modulus_mpa", "density_g_cm3", "poisson_ratio", "elements",
                    "volume_mm3", "min_modulus_mpa", "max_modulus_mpa"]


def write_materials_tsv(model: FEModel, path):
    """One row per material (its number is the Gmsh elementary entity and FEBio id)."""
    rows = [{"material": m["name"], "number": j, **{k: m.get(k) for k in MATERIAL_COLUMNS[2:]}}
            for j, m in enumerate(model.materials, start=1)]
    write_rows_tsv(rows, MATERIAL_COLUMNS, path)


def write_all(model: FEModel, inp=None, msh=None, feb=None, materials=None, heading="vertebraflow"):
    """Write whichever of the four files are given."""
    if inp is not None:
        write_abaqus(model, inp, heading=heading)
    if msh is not None:
        write_gmsh(model, msh)
    if feb is not None:
        write_febio(model, feb)
    if materials is not None:
        write_materials_tsv(model, materials)
