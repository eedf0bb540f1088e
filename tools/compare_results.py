"""Compare two ``results/`` trees: are the outputs of a refactor bitwise the same?

Meshes, masks, FE files, pictures and viewers must be byte-identical. Tables
(``.tsv``) and sidecars (``.json``) are compared with every ``seconds*`` or ``*seconds`` column or
key removed, since timings differ between any two runs. Logs, benchmark files and
Snakemake's own bookkeeping are skipped.

Usage: ``python tools/compare_results.py OLD NEW``; exits 1 and lists what differs.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import sys
from pathlib import Path

SKIP_PARTS = {"logs", "benchmarks"}
SKIP_SUFFIXES = {".log", ".snakemake_timestamp"}


def _timing(name: str) -> bool:
    return name.startswith("seconds") or name.endswith("seconds")


def _timeless(value):
    if isinstance(value, dict):
        return {k: _timeless(v) for k, v in value.items() if not _timing(k)}
    if isinstance(value, list):
        return [_timeless(v) for v in value]
    return value


def _content(path: Path) -> str:
    if path.suffix == ".json":
        return json.dumps(_timeless(json.loads(path.read_text())), sort_keys=True)
    if path.suffix == ".tsv":
        rows = list(csv.reader(io.StringIO(path.read_text()), delimiter="\t"))
        if not rows:
            return ""
        keep = [i for i, name in enumerate(rows[0]) if not _timing(name)]
        return "\n".join("\t".join(r[i] for i in keep if i < len(r)) for r in rows)
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _files(root: Path) -> dict[str, Path]:
    out = {}
    for p in root.rglob("*"):
        rel = p.relative_to(root)
        if p.is_file() and not SKIP_PARTS & set(rel.parts) and p.suffix not in SKIP_SUFFIXES:
            out[str(rel)] = p
    return out


def compare(old: Path, new: Path) -> list[str]:
    """Lines naming every file missing on one side or different in content."""
    a, b = _files(old), _files(new)
    problems = [f"only in {old}: {k}" for k in sorted(a.keys() - b.keys())]
    problems += [f"only in {new}: {k}" for k in sorted(b.keys() - a.keys())]
    problems += [f"differs: {k}" for k in sorted(a.keys() & b.keys()) if _content(a[k]) != _content(b[k])]
    return problems


if __name__ == "__main__":
    old, new = map(Path, sys.argv[1:3])
    problems = compare(old, new)
    print("\n".join(problems) or f"same: {len(_files(old))} files")
    sys.exit(1 if problems else 0)
