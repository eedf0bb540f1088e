"""One coercion step for config values, before the schema validates them.

Config values reach the workflow in two ways that do not keep types:

- YAML 1.1 (PyYAML, which Snakemake uses for ``configfile:``) reads numbers in exponent
  form without a dot and a signed exponent as strings: ``1e9``, ``1.0e300``, ``5e-1``;
- Snakemake parses a nested ``--config key={a: true, b: 1.5}`` value with YAML's
  BaseLoader, which keeps *every* scalar a string (``'true'``, ``'1.5'``); only
  top-level values are tried as int, float and bool.

:func:`coerce_config` walks the config along the JSON schema and turns a string into the
type the schema asks for at that key -- boolean, integer, number or null -- when the
string spells one (strings stay strings where the schema wants a string, so a file named
``1e9`` is not turned into a number). It then refuses every number that is not finite
(NaN, inf: JSON Schema's ``minimum``/``maximum`` let NaN through) naming the key, so a
dry run refuses it before any job. Bounds and types are left to the schema.

The schema is the one place of every default: :func:`fill_defaults` fills a config with
them as Snakemake's ``validate`` does, so code outside the workflow (tests, benchmarks)
calls the stages with the workflow's values (:func:`schema_defaults`).
"""
from __future__ import annotations

import copy
import math
import re
from pathlib import Path

import yaml

TRUE, FALSE = {"true", "yes", "on"}, {"false", "no", "off"}
NULL = {"null", "~", "none"}
NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")
NON_FINITE = re.compile(r"^[+-]?\.?(nan|inf|infinity)$", re.IGNORECASE)
#: the workflow's config schema (workflow/schemas/config.schema.yaml of the repository)
SCHEMA = Path(__file__).resolve().parents[3] / "workflow" / "schemas" / "config.schema.yaml"


class ConfigError(ValueError):
    """A config value that cannot be used; the message names the key and the value."""


def coerce_config(config, schema):
    """Coerce ``config`` in place to the types ``schema`` asks for and refuse non-finite numbers.

    ``schema`` is the config's JSON schema (a dict, or the path of its YAML file).
    Returns ``config``. Raises :class:`ConfigError` listing every non-finite number.
    """
    if not isinstance(schema, dict):
        schema = yaml.safe_load(Path(schema).read_text())
    problems = []
    _walk(config, schema, "", problems)
    if problems:
        raise ConfigError(f"config has {len(problems)} problem(s):\n  - " + "\n  - ".join(problems))
    return config


def fill_defaults(config, schema=SCHEMA):
    """Fill ``config`` in place with the ``schema``'s defaults (a dict, or its YAML file) and return it.

    As ``snakemake.utils.validate(..., set_default=True)``: a missing key takes its
    ``default``, then an object's own keys are filled inside it (an object's ``default: {}``
    is what lets its children's defaults apply when the whole object is missing).
    """
    if not isinstance(schema, dict):
        schema = yaml.safe_load(Path(schema).read_text())
    for key, sub in schema.get("properties", {}).items():
        if "default" in sub and key not in config:
            config[key] = copy.deepcopy(sub["default"])
        if isinstance(config.get(key), dict) and "properties" in sub:
            fill_defaults(config[key], sub)
    return config


def schema_defaults(schema=SCHEMA):
    """The config the schema's defaults alone make (what a run without a config file uses)."""
    return fill_defaults({}, schema)


def coerce_value(value, types):
    """``value`` as one of the JSON-schema ``types`` it spells (booleans, numbers, null), else unchanged."""
    if isinstance(value, float) and "integer" in types and math.isfinite(value) and value.is_integer():
        return int(value)
    if not isinstance(value, str):
        return value
    text = value.strip()
    low = text.lower()
    if "boolean" in types and low in TRUE | FALSE:
        return low in TRUE
    if "null" in types and low in NULL:
        return None
    if ("integer" in types or "number" in types) and (NUMBER.match(text) or NON_FINITE.match(text)):
        if re.fullmatch(r"[+-]?\d+", text):
            return int(text)
        number = float(re.sub(r"^([+-]?)\.", r"\1", text))  # YAML's .nan / .inf
        if "integer" in types and math.isfinite(number) and number.is_integer():
            return int(number)
        return number
    return value


def _walk(config, schema, prefix, problems):
    properties = schema.get("properties", {})
    for key, value in list(config.items()):
        sub = properties.get(key)
        where = f"{prefix}{key}"
        if sub is None:
            _check_finite(value, where, problems)
            continue
        types = _types(sub)
        if isinstance(value, dict) and "object" in types:
            _walk(value, sub, f"{where}.", problems)
            continue
        value = config[key] = coerce_value(value, types)
        _check_finite(value, where, problems)


def _types(schema):
    kind = schema.get("type", [])
    kinds = set([kind] if isinstance(kind, str) else kind)
    if "enum" in schema and not kinds:
        kinds = {type(v).__name__ for v in schema["enum"]}
    return kinds


def _check_finite(value, where, problems):
    if isinstance(value, float) and not math.isfinite(value):
        problems.append(f"{where}: {value} is not a finite number")
    elif isinstance(value, dict):
        for key, item in value.items():
            _check_finite(item, f"{where}.{key}", problems)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_finite(item, f"{where}[{i}]", problems)
