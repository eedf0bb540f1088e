"""The anatomy every layer names: vertebra levels and their order, control-point names.

The bottom of the package (it imports nothing of it), so that reading, fitting,
meshing and stacking all speak of the same levels and points.  Levels are named
``C1..C7``, ``T1..T12``, ``L1..L5``, ``S1`` and always handled in anatomical order
(cranial first), see :func:`level_order`.  Control points are the six
stereo-radiographic points :data:`CONTROL_POINTS` and the optional :data:`EXTENDED`
ones; files written with the reference paper's names are read through
:data:`PAPER_NAMES` (the evidence for that mapping: :mod:`vertebraflow.io.control_points`).
Unusable control points are a :class:`ControlPointError` wherever they are found.
"""
from __future__ import annotations

import re
import reprlib


# ------------------------------------------------------------------ levels
#: All level names in anatomical order (cranial first); the index is the level label.
LEVELS = tuple([f"C{i}" for i in range(1, 8)] + [f"T{i}" for i in range(1, 13)]
               + [f"L{i}" for i in range(1, 6)] + ["S1"])
_LEVEL_INDEX = {name: i for i, name in enumerate(LEVELS)}
_LEVEL_RE = re.compile(r"^(?:vertebrae_)?([CTLS])(\d{1,2})$", re.IGNORECASE)


def level_order(name) -> int:
    """Anatomical index of a level name: ``C1`` -> 0 ... ``C7`` -> 6, ``T1`` -> 7 ...
    ``T12`` -> 18, ``L1`` -> 19 ... ``L5`` -> 23, ``S1`` -> 24.

    Case-insensitive; TotalSegmentator's ``vertebrae_L3`` is accepted too.  Use as a
    sort key: ``sorted(levels, key=level_order)``.  Raises ``ValueError`` otherwise.
    """
    return _LEVEL_INDEX[canonical_level(name)]


def canonical_level(name) -> str:
    """``'l3'``, ``'vertebrae_L3'`` -> ``'L3'``; ``ValueError`` for an unknown level."""
    m = _LEVEL_RE.match(str(name).strip())
    if m:
        canon = f"{m.group(1).upper()}{int(m.group(2))}"
        if canon in _LEVEL_INDEX:
            return canon
    raise ValueError(f"unknown vertebra level {name!r}; expected one of C1..C7, T1..T12, L1..L5, S1")


def sorted_levels(levels):
    """Level names sorted cranial -> caudal (names kept as given); duplicates rejected."""
    levels = list(levels)
    canon = [canonical_level(n) for n in levels]
    if len(set(canon)) != len(canon):
        raise ValueError(f"level given twice: {levels}")
    return sorted(levels, key=level_order)


# ------------------------------------------------------------------ control points
#: The six stereo-radiographic control points per vertebra (Aubin et al. 1997), in the
#: order files are written: centres of the superior and inferior end plates, superior
#: and inferior extremities of each pedicle.
CONTROL_POINTS = (
    "endplate_superior_center",
    "endplate_inferior_center",
    "left_pedicle_superior",
    "left_pedicle_inferior",
    "right_pedicle_superior",
    "right_pedicle_inferior",
)

#: The optional extended set (detected on every standard model; a subject file may give
#: any of them): process tips and the end-plate rims.
EXTENDED = (
    "spinous_process_tip",
    "left_transverse_process_tip",
    "right_transverse_process_tip",
    "left_superior_articular_tip",
    "right_superior_articular_tip",
    "left_inferior_articular_tip",
    "right_inferior_articular_tip",
    "endplate_superior_anterior",
    "endplate_superior_posterior",
    "endplate_superior_left",
    "endplate_superior_right",
    "endplate_inferior_anterior",
    "endplate_inferior_posterior",
    "endplate_inferior_left",
    "endplate_inferior_right",
)

#: Every name the detector writes (a standard model given by the user may have others).
ALL_NAMES = CONTROL_POINTS + EXTENDED

#: The reference paper's names (Tables 2-3, the earlier releases' files) -> ours; see the
#: module docstring for the evidence (front = superior, back = inferior, left <-> right).
PAPER_NAMES = {
    "endplate_center_front": "endplate_superior_center",
    "endplate_center_back": "endplate_inferior_center",
    "left_pedicle_front": "right_pedicle_superior",
    "left_pedicle_back": "right_pedicle_inferior",
    "right_pedicle_front": "left_pedicle_superior",
    "right_pedicle_back": "left_pedicle_inferior",
}

#: Values quoted in error messages are cut to this many characters.
MAX_VALUE_CHARS = 60

_REPR = reprlib.Repr()   # Python 3.11: attributes, not constructor arguments
_REPR.maxlevel, _REPR.maxtuple, _REPR.maxlist, _REPR.maxdict = 3, 6, 6, 6
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = MAX_VALUE_CHARS


def short_repr(value, limit=MAX_VALUE_CHARS):
    """A repr of ``value`` of at most ``limit`` characters, computed without building the whole repr
    (a hostile file must not make a huge message, nor spend memory on one)."""
    text = _REPR.repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


class ControlPointError(ValueError):
    """Control points are unusable; the message names the file and row when known.

    Attributes ``path`` (file or ``None``), ``where`` (e.g. ``"row 4"`` or
    ``"markups[0].controlPoints[2]"``, or ``None``) and ``landmark`` (or ``None``).
    """

    def __init__(self, message, path=None, where=None, landmark=None):
        self.path = None if path is None else str(path)
        self.where = where
        self.landmark = landmark
        self.detail = message
        prefix = ", ".join(str(p) for p in (path, where) if p is not None)
        if landmark is not None:
            prefix = f"{prefix} (landmark {short_repr(landmark)})" if prefix else f"landmark {short_repr(landmark)}"
        super().__init__(f"{prefix}: {message}" if prefix else message)
