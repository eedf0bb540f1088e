"""config/README.md documents every config key with the schema's default (the one place of each)."""
import re
from pathlib import Path

import yaml

from vertebraflow.workflow.config import SCHEMA, coerce_config, fill_defaults, schema_defaults

REPO = Path(__file__).resolve().parents[1]
ROW = re.compile(r"^\| `([^`]+)` \| `([^`]*)` \|", re.M)


def schema_keys(schema, prefix=""):
    """``{dotted key: default}`` of every leaf of the schema."""
    keys = {}
    for key, sub in schema.get("properties", {}).items():
        if "properties" in sub:
            keys |= schema_keys(sub, f"{prefix}{key}.")
        else:
            keys[prefix + key] = sub["default"]
    return keys


def documented():
    rows = ROW.findall((REPO / "config" / "README.md").read_text())
    return {key: yaml.safe_load(default) for key, default in rows}, [key for key, _ in rows]


def test_readme_and_schema_name_the_same_keys_with_the_same_defaults():
    schema = yaml.safe_load(SCHEMA.read_text())
    expected = schema_keys(schema)
    docs, order = documented()
    assert len(order) == len(set(order)), "a key is documented twice"
    assert sorted(set(docs) - set(expected)) == [], "documented keys the schema does not have"
    assert sorted(set(expected) - set(docs)) == [], "schema keys config/README.md does not document"
    wrong = {k: (docs[k], expected[k]) for k in expected if docs[k] != expected[k] or type(docs[k]) is not type(expected[k])}
    assert wrong == {}, "README default != schema default"


def test_every_leaf_has_a_default_and_every_object_fills_its_children():
    """Each object has ``default: {}`` so that a config without it gets its children's defaults."""
    def objects(schema, where):
        for key, sub in schema.get("properties", {}).items():
            assert "default" in sub, f"{where}{key} has no default"
            if "properties" in sub:
                assert sub["default"] == {}, f"{where}{key}: an object's default must be {{}}"
                yield from objects(sub, f"{where}{key}.")
            yield f"{where}{key}"

    list(objects(yaml.safe_load(SCHEMA.read_text()), ""))
    defaults = schema_defaults()
    for key, value in schema_keys(yaml.safe_load(SCHEMA.read_text())).items():
        node = defaults
        for part in key.split("."):
            node = node[part]
        assert node == value, key


def test_the_loader_fills_the_defaults_as_snakemake_validate_does():
    from snakemake.utils import validate

    for config in ({}, {"cdt": {}}, {"material": {"law": {"exponent": 2.0}}}, {"spine": {"disc": {}}}):
        ours, theirs = fill_defaults(yaml.safe_load(yaml.safe_dump(config))), yaml.safe_load(yaml.safe_dump(config))
        validate(theirs, schema=str(SCHEMA))
        assert ours == theirs


def test_the_bundled_config_sets_only_schema_keys_and_changes_no_default():
    """config/config.yaml shows what a run usually sets, with the schema's values: its effective
    config is the schema's defaults (the bundled example runs with the defaults)."""
    config = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    coerce_config(config, SCHEMA)
    assert fill_defaults(config) == schema_defaults()
