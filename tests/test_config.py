"""Config values: one coercion step (YAML 1.1 exponent strings, --config strings), NaN/inf refused,
and bounds on every costly value, so a dry run already refuses them (issue 12)."""
from __future__ import annotations

import re

import pytest
import yaml
from snakemake.exceptions import WorkflowError
from snakemake.utils import validate

from vertebraflow.workflow.config import ConfigError, coerce_config, coerce_value

from conftest import REPO, make_workdir, snakemake

SCHEMA = REPO / "workflow" / "schemas" / "config.schema.yaml"


def checked(text):
    """A config file's text as the workflow sees it: YAML 1.1, coerced, validated with defaults."""
    config = yaml.safe_load(text)
    coerce_config(config, SCHEMA)
    validate(config, schema=str(SCHEMA))
    return config


def test_exponent_numbers_that_yaml_11_reads_as_strings_are_numbers():
    raw = yaml.safe_load("resample_mm: 5e-1\ncdt: {edge_length_mm: 1e0}\ndecimate: {target_vertices: 1e3}\n")
    assert raw["resample_mm"] == "5e-1" and raw["decimate"]["target_vertices"] == "1e3"  # PyYAML's YAML 1.1
    config = checked("resample_mm: 5e-1\ncdt: {edge_length_mm: 1e0}\ndecimate: {target_vertices: 1e3}\n")
    assert config["resample_mm"] == 0.5 and config["cdt"]["edge_length_mm"] == 1.0
    assert config["decimate"]["target_vertices"] == 1000 and isinstance(config["decimate"]["target_vertices"], int)


@pytest.mark.parametrize("text,pattern", [
    ("cdt: {edge_length_mm: 1e-6}", r"1e-06 is less than the minimum of 0.4"),
    ("marching_cubes: {smoothing_iterations: 1e9}", r"1000000000 is greater than the maximum of 1000"),
    ("marching_cubes: {smoothing_iterations: 1000000000}", r"1000000000 is greater than the maximum of 1000"),
    ("resample_mm: 1e-6", r"1e-06 is less than the minimum of 0.25"),
    ("resample_mm: 1e6", r"1000000.0 is greater than the maximum of 5"),
    ("resample_mm: 1.0e300", r"1e\+300 is greater than the maximum of 5"),
    ("cdt: {poisson_depth: 20}", r"20 is greater than the maximum of 12"),
    ("decimate: {target_vertices: 1e7}", r"10000000 is greater than the maximum of 100000"),
    ("roi: {margin_mm: 1e4}", r"10000.0 is greater than the maximum of 100"),
    ("segmentation: {label_dilation_mm: 500}", r"500 is greater than the maximum of 20"),
    ("ingest: {max_slice_mb: 1e6}", r"1000000.0 is greater than the maximum of 4096"),
])
def test_costly_values_out_of_bounds_are_refused(text, pattern):
    with pytest.raises(WorkflowError, match=pattern):
        checked(text)


@pytest.mark.parametrize("text,key", [
    ("resample_mm: .nan", "resample_mm: nan"),
    ("cdt: {edge_length_mm: .inf}", "cdt.edge_length_mm: inf"),
    ("kriging: {nugget: .nan}", "kriging.nugget: nan"),
    ("roi: {margin_mm: -.inf}", "roi.margin_mm: -inf"),
    ("resample_mm: 1e999", "resample_mm: inf"),
])
def test_nan_and_inf_refused_naming_the_key(text, key):
    with pytest.raises(ConfigError, match=re.escape(key) + " is not a finite number"):
        checked(text)


def test_nan_would_pass_the_schema_bounds_alone():
    """Why the explicit check: JSON Schema's minimum/maximum compare False with NaN, so NaN passes."""
    validate({"kriging": {"nugget": float("nan")}}, schema=str(SCHEMA))


def test_strings_that_spell_booleans_numbers_and_null():
    assert coerce_value("true", {"boolean"}) is True and coerce_value("False", {"boolean"}) is False
    assert coerce_value("12", {"integer"}) == 12 and coerce_value("1.5", {"number", "null"}) == 1.5
    assert coerce_value("null", {"number", "null"}) is None
    assert coerce_value("1e9", {"string"}) == "1e9"          # a file name stays a name
    assert coerce_value("maybe", {"boolean"}) == "maybe"     # left for the schema to refuse
    config = {"vertebrae": "1e9", "ingest": {"resample_uneven_slices": "true", "max_series_mb": "null"},
              "resample_mm": "null"}
    coerce_config(config, SCHEMA)
    assert config == {"vertebrae": "1e9", "ingest": {"resample_uneven_slices": True, "max_series_mb": None},
                      "resample_mm": None}


def test_defaults_are_valid_and_the_bundled_config_is_unchanged_by_coercion():
    text = (REPO / "config" / "config.yaml").read_text()
    config = checked(text)
    assert config["ingest"]["correct_gantry_tilt"] is False and config["ingest"]["keep_series_description"] is False
    assert config["ingest"]["max_series_mb"] is None and config["ingest"]["max_slice_mb"] == 64
    raw = yaml.safe_load(text)
    coerce_config(raw, SCHEMA)
    assert raw == yaml.safe_load(text)


# --- through snakemake's command line (dry runs) ------------------------------------------


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return make_workdir(tmp_path_factory.mktemp("config"))


@pytest.mark.slow
def test_nested_config_booleans_from_the_command_line(workdir):
    """``--config "ingest={resample_uneven_slices: true}"`` was refused: "'true' is not of type 'boolean'"."""
    res = snakemake(workdir, "-n", "--config", "ingest={resample_uneven_slices: true, correct_gantry_tilt: yes}",
                    "cdt={edge_length_mm: 1.5, poisson_depth: 6}", "resample_mm=null", "--", "results/standard/L3/cdt.vtu",
                    check=False)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-3000:]
    assert "rule ingest" in out and "rule cdt" in out


@pytest.mark.slow
@pytest.mark.parametrize("arg,pattern", [
    ("cdt={edge_length_mm: 1e-6}", "1e-06 is less than the minimum of 0.4"),
    ("marching_cubes={smoothing_iterations: 1000000000}", "1000000000 is greater than the maximum of 1000"),
    ("resample_mm=1e6", "is greater than the maximum of 5"),
    ("resample_mm=1e-6", "is less than the minimum of 0.25"),
    ("resample_mm=nan", "resample_mm: nan is not a finite number"),
    # the same values in a config file, written so that YAML 1.1 reads them as numbers
    ("file:cdt: {edge_length_mm: 0.000001}", "1e-06 is less than the minimum of 0.4"),
    ("file:marching_cubes: {smoothing_iterations: 1000000000}", "1000000000 is greater than the maximum of 1000"),
    ("file:resample_mm: 1.0e+6", "is greater than the maximum of 5"),
    ("file:cdt: {edge_length_mm: .nan}", "cdt.edge_length_mm: nan is not a finite number"),
])
def test_dry_run_refuses_costly_or_non_finite_values(workdir, tmp_path, arg, pattern):
    if arg.startswith("file:"):
        extra = tmp_path / "extra.yaml"
        extra.write_text(arg[len("file:"):] + "\n")
        res = snakemake(workdir, "-n", "--configfile", str(extra), check=False)
    else:
        res = snakemake(workdir, "-n", "--config", arg, check=False)
    out = res.stdout + res.stderr
    assert res.returncode != 0 and pattern in out, out[-3000:]
    assert "rule ingest" not in out and not (workdir / "results").exists()
