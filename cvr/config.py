"""Load and validate the configuration against the schema, ``cvr/schemas/config.schema.yaml``
(package data; ``workflow/schemas/config.schema.yaml`` links to it for Snakemake).

Both the Snakefile and every `cvr` subcommand validate with the same schema and fill
the same defaults, so a stage run by hand behaves as it does in the DAG.
"""

from __future__ import annotations

import copy
import functools
import json
import math
import re
from importlib import resources
from pathlib import Path

import jsonschema
import yaml

from cvr.errors import CvrError

SCHEMA = resources.files("cvr") / "schemas" / "config.schema.yaml"
SCHEMA_PATH = Path(str(SCHEMA))  # a file on disk in any install that is not a zip


@functools.cache
def _schema() -> dict:
    return yaml.safe_load(SCHEMA.read_text())


def _with_defaults(validator_class):
    validate_properties = validator_class.VALIDATORS["properties"]

    def set_defaults(validator, properties, instance, schema):
        if isinstance(instance, dict):
            for name, sub in properties.items():
                if "default" in sub and name not in instance:
                    instance[name] = copy.deepcopy(sub["default"])
        yield from validate_properties(validator, properties, instance, schema)

    return jsonschema.validators.extend(validator_class, {"properties": set_defaults})


_Validator = _with_defaults(jsonschema.Draft202012Validator)


def _describe(error: jsonschema.ValidationError) -> str:
    where = ".".join(str(p) for p in error.absolute_path) or "(top level)"
    if error.validator == "additionalProperties":
        return f"{where}: {error.message}"
    if error.validator == "type":
        return f"config key {where} must be of type {error.validator_value}, got {error.instance!r}"
    word = re.fullmatch(r"\^(\w+)\$", str(error.validator_value)) if error.validator == "pattern" else None
    if word and "number" in (error.schema.get("type") or []):  # a number, or one word (fill_value's auto)
        return f"config key {where} must be a number or {word.group(1)}, got {error.instance!r}"
    return f"config key {where}: {error.message}"


def _nonfinite_key(value, where: tuple = ()) -> str | None:
    """The dotted key of the first NaN or infinite number in ``value`` (JSON Schema's number takes them)."""
    if isinstance(value, float) and not math.isfinite(value):
        return ".".join(map(str, where))
    if isinstance(value, dict):
        items = value.items()
    elif isinstance(value, list):
        items = enumerate(value)
    else:
        return None
    for key, sub in items:
        found = _nonfinite_key(sub, (*where, key))
        if found is not None:
            return found
    return None


def _value_at(config, dotted: str):
    value = config
    for key in dotted.split("."):
        value = value[int(key)] if isinstance(value, list) else value[key]
    return value


#: a number as YAML 1.2 writes it; YAML 1.1 (PyYAML's, Snakemake's) reads ``1e-3`` and ``1e35``,
#: with no dot, as text
_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _numbers_read_as_text(config: dict, errors: list) -> bool:
    """Each value the schema wants a number at that the YAML reader gave as text of one (``1e-3``)
    made that number, in place; whether any was."""
    changed = False
    for error in errors:
        wanted = error.schema.get("type", []) if isinstance(error.schema, dict) else []
        wanted = wanted if isinstance(wanted, list) else [wanted]
        text = error.instance  # refused as text: of the wrong type, or not the text the key takes ("auto")
        if error.validator not in ("type", "pattern") or not isinstance(text, str) or not _NUMBER.match(text.strip()):
            continue
        value = float(text)
        if not math.isfinite(value):  # 1e400: left as text, refused as one
            continue
        if "number" not in wanted and not ("integer" in wanted and value.is_integer()):
            continue
        *parents, last = list(error.absolute_path)
        holder = _value_at(config, ".".join(map(str, parents))) if parents else config
        holder[last] = int(value) if "number" not in wanted else value
        changed = True
    return changed


def validate(config: dict, source: str = "config") -> dict:
    """Validate ``config`` in place, filling defaults; return it.

    Raises CvrError with one sentence naming the file and the first bad key.
    """
    if not isinstance(config, dict):
        raise CvrError(f"{source}: the config must be a mapping of keys to values.")
    bad = _nonfinite_key(config)
    if bad is not None:
        raise CvrError(f"{source}: config key {bad} is {_value_at(config, bad)}, not a finite number.")
    validator = _Validator(_schema())
    errors = sorted(validator.iter_errors(config), key=lambda e: list(e.absolute_path))
    while errors and _numbers_read_as_text(config, errors):  # then the rest are checked again
        errors = sorted(validator.iter_errors(config), key=lambda e: list(e.absolute_path))
    if errors:
        raise CvrError(f"{source}: {_describe(errors[0])}.")
    return config


def load(source: str | Path | dict | None) -> dict:
    """Load a config from a YAML file, an inline JSON/YAML mapping, or a dict."""
    if source is None:
        return validate({}, "defaults")
    if isinstance(source, dict):
        return validate(copy.deepcopy(source), "config")
    text = str(source)
    if text.lstrip().startswith("{"):
        try:
            return validate(json.loads(text), "inline config")
        except json.JSONDecodeError as e:
            raise CvrError(f"inline config is not valid JSON: {e.msg}.") from None
    path = Path(text)
    if not path.is_file():
        raise CvrError(f"{path}: config file not found.")
    try:
        with open(path) as f:
            data = yaml.safe_load(f)
    except yaml.YAMLError as e:
        raise CvrError(f"{path}: not valid YAML ({str(e).splitlines()[0]}).") from None
    except UnicodeDecodeError:
        raise CvrError(f"{path}: the config file is not UTF-8 text.") from None
    return validate(data if data is not None else {}, str(path))


#: the config sections each stage reads, and no others: the rules pass a stage these alone
#: (so that a change elsewhere does not rerun it), and ``cvr <stage>`` gives it the same, so a
#: stage that reads a section not listed here fails in both ways alike, never on defaults
STAGE_SECTIONS: dict[str, list[str]] = {
    "synth": ["dataset", "results", "synthetic"],
    "ingest": ["dataset", "results", "synthetic", "input", "ingest", "dask"],
    "normalise": ["dask"],
    "train": ["seed", "model", "train"],
    "encode": ["seed", "train", "encode", "dask", "blocks"],
    "metrics": ["seed", "train", "encode", "metrics", "dask", "blocks"],
    "render": ["train", "render"],
    "filters": ["render.filters"],
    "comparison": ["train", "metrics", "render"],
    "report": ["dataset", "results"],
}


class StageConfig(dict):
    """A stage's sections of the config; reading another is a bug, named as such."""

    stage = ""

    def __missing__(self, key):
        raise KeyError(f"stage {self.stage} read config section {key!r}, which STAGE_SECTIONS in cvr/config.py "
                       "does not give it; add it there")  # fmt: skip

    def get(self, key, default=None):
        if key not in self:
            self.__missing__(key)
        return super().get(key, default)


def for_stage(config: dict, stage: str) -> StageConfig:
    """The sections of ``config`` that ``stage`` reads (:data:`STAGE_SECTIONS`); a dotted entry
    (``render.filters``) gives the stage that key of the section alone."""
    out = StageConfig()
    out.stage = stage
    for entry in STAGE_SECTIONS[stage]:
        section, _, key = entry.partition(".")
        if not key:
            out[section] = config[section]
            continue
        part = out.setdefault(section, StageConfig())
        part.stage = stage
        part[key] = config[section][key]
    return out


def dataset_dir(config: dict) -> Path:
    """``{results}/{dataset}``, refused if the name could reach outside ``results``."""
    name = str(config["dataset"])
    if name in ("", ".", "..") or "/" in name or "\\" in name or name.startswith("."):
        raise CvrError(f"config key dataset {name!r}: must be a plain folder name inside results.")
    results = Path(config["results"])
    return results / name
