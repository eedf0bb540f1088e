"""The axial compression load case of one vertebra, for CalculiX (``.inp``) and FEBio (``.feb``).

Load case (the platen test of cadaveric studies, the end plates embedded in bone cement):
the inferior end plate's nodes are fixed in all three directions; the superior end
plate's nodes are all moved by ``-d`` along the vertebra's own superior axis (no lateral
motion, as under a cemented rigid platen). Linear elastic, one static step; the
stiffness is the reaction force along the axis over ``d``. The regions are those of
:mod:`vertebraflow.fe.regions`; the output requests the reaction-force totals of both
plates and the strain of every element (``.dat``), and displacement, reaction force,
strain and stress for post-processing (``.frd``; FEBio: plot file and log files).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from vertebraflow.fe.export import FEModel, _fmt, write_abaqus, write_febio
from vertebraflow.geometry.tets import _TET_FACES


def add_regions(model: FEModel, part, regions):
    """A copy of ``model`` with one part's regions (:func:`..regions.vertebra_regions`, part-local
    indices) in global numbering, and its axes as header notes."""
    offset = model.node_offsets[model.part_names.index(part)]
    node_sets = {**model.node_sets, **{k: np.asarray(v) + offset for k, v in regions["node_sets"].items()}}
    element_sets = {**model.element_sets,
                    **{k: model.element_index(part, v) for k, v in regions["element_sets"].items()}}
    surfaces = {**model.surfaces, **{k: (model.element_index(part, e), np.asarray(o))
                                     for k, (e, o) in regions["surfaces"].items()}}
    f = regions["frame"]
    notes = [*model.notes, f"{part} axes (unit vectors, LPS): origin {_vec(f['origin'])} mm; superior "
             f"{_vec(f['superior'])}; anterior {_vec(f['anterior'])}; left {_vec(f['left'])}"]
    return replace(model, node_sets=node_sets, element_sets=element_sets, surfaces=surfaces, notes=notes)


def _vec(v):
    return "(" + ", ".join(f"{x:.6f}" for x in v) + ")"


def abaqus_step(part, superior, displacement_mm, solver=None):
    """``*BOUNDARY`` and ``*STEP`` lines of the compression of ``part``; ``solver`` names
    ccx's equation solver (e.g. ``ITERATIVE CHOLESKY``), None: its default (SPOOLES)."""
    u = -float(displacement_mm) * np.asarray(superior, dtype=np.float64)
    top, bottom = f"{part}_endplate_superior", f"{part}_endplate_inferior"
    return ["** compression along the superior axis: inferior end plate fixed, superior end plate moved "
            f"by {_fmt(displacement_mm)} mm along -superior", "*BOUNDARY", f"{bottom}, 1, 3, 0.0",
            "*STEP", "*STATIC" + (f", SOLVER={solver}" if solver else ""), "*BOUNDARY",
            *[f"{top}, {i}, {i}, {_fmt(u[i - 1])}" for i in (1, 2, 3)],
            f"*NODE PRINT, NSET={top}, TOTALS=ONLY", "RF", f"*NODE PRINT, NSET={bottom}, TOTALS=ONLY", "RF",
            f"*EL PRINT, ELSET={part}", "E", "*NODE FILE", "U, RF", "*EL FILE", "E, S", "*END STEP"]


def febio_sections(part, superior, displacement_mm, top_nodes, bottom_nodes):
    """(Boundary + LoadData lines, Output lines) of the same load case in FEBio 4.0; the
    log files list the plates' nodes (0-based ``top_nodes``/``bottom_nodes``) as the
    manual's ``node_data`` does."""
    u = -float(displacement_mm) * np.asarray(superior, dtype=np.float64)
    top, bottom = f"{part}_endplate_superior", f"{part}_endplate_inferior"
    boundary = ["  <Boundary>", f'    <bc name="fixed_inferior" type="zero displacement" node_set="{bottom}">',
                "      <x_dof>1</x_dof>", "      <y_dof>1</y_dof>", "      <z_dof>1</z_dof>", "    </bc>"]
    for dof, value in zip("xyz", u):
        boundary += [f'    <bc name="superior_{dof}" type="prescribed displacement" node_set="{top}">',
                     f"      <dof>{dof}</dof>", f'      <value lc="1">{_fmt(value)}</value>',
                     "      <relative>0</relative>", "    </bc>"]
    boundary += ["  </Boundary>", "  <LoadData>", '    <load_controller id="1" name="ramp" type="loadcurve">',
                 "      <interpolate>LINEAR</interpolate>", "      <points>", "        <pt>0,0</pt>",
                 "        <pt>1,1</pt>", "      </points>", "    </load_controller>", "  </LoadData>"]
    output = ['    <plotfile type="febio">', '      <var type="displacement"/>', '      <var type="stress"/>',
              '      <var type="Lagrange strain"/>', '      <var type="reaction forces"/>', "    </plotfile>",
              "    <logfile>"]
    for plate, ids in (("superior", top_nodes), ("inferior", bottom_nodes)):
        output.append(f'      <node_data data="Rx;Ry;Rz" delim="," file="{part}_reaction_{plate}.txt">'
                      f'{",".join(str(int(i) + 1) for i in ids)}</node_data>')
    output.append("    </logfile>")
    return boundary, output


def write_compression(model: FEModel, part, superior, inp=None, feb=None, *, displacement_mm, heading=None,
                      solver=None):
    """The ready-to-run compression model of ``part`` (``model`` holds its regions), the superior plate
    moved by ``displacement_mm`` (config ``virtual_test.displacement_mm``)."""
    heading = heading or f"vertebraflow compression test of {part}"
    if inp is not None:
        write_abaqus(model, inp, heading=heading, step=abaqus_step(part, superior, displacement_mm, solver=solver))
    if feb is not None:
        boundary, output = febio_sections(part, superior, displacement_mm,
                                          model.node_sets[f"{part}_endplate_superior"],
                                          model.node_sets[f"{part}_endplate_inferior"])
        write_febio(model, feb, time_steps=1, step_size=1.0, boundary=boundary, output=output)


#: ccx/Abaqus C3D10 mid-side nodes 5..10: edges 1-2, 2-3, 3-1, 1-4, 2-4, 3-4 (0-based pairs)
C3D10_EDGES = np.array([[0, 1], [1, 2], [2, 0], [0, 3], [1, 3], [2, 3]])


def quadratic(model: FEModel):
    """The model with straight-sided quadratic tets (C3D10): a node at every edge's midpoint,
    added to each node set that holds both of the edge's ends and lies on one of its
    surfaces' faces (end-plate sets), or that holds both ends (other sets)."""
    t = model.tets[:, :4]
    edges = np.sort(t[:, C3D10_EDGES].reshape(-1, 2), axis=1)
    unique, inverse = np.unique(edges, axis=0, return_inverse=True)
    mid = len(model.nodes) + np.arange(len(unique))
    nodes = np.vstack([model.nodes, 0.5 * (model.nodes[unique[:, 0]] + model.nodes[unique[:, 1]])])
    tets = np.hstack([t, mid[inverse.ravel()].reshape(-1, 6)])
    node_sets = {}
    for name, ids in model.node_sets.items():
        if name in model.surfaces:
            e, o = model.surfaces[name]
            tri = t[np.asarray(e)[:, None], _TET_FACES[np.asarray(o)]]
            face_edges = np.sort(tri[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
            keep = np.isin(_rows(unique), _rows(face_edges))
        else:
            keep = np.isin(unique, ids).all(axis=1)
        node_sets[name] = np.concatenate([ids, mid[keep]])
    return replace(model, nodes=nodes, tets=tets, node_sets=node_sets)


def _rows(pairs):
    """One int64 key per (a, b) row."""
    pairs = np.asarray(pairs, dtype=np.int64)
    return pairs[:, 0] * 2 ** 31 + pairs[:, 1]
