import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cvr import config as cvr_config
from cvr.errors import CvrError


def test_defaults_are_filled_in_nested_sections():
    cfg = cvr_config.load({"train": {"max_steps": 5}})
    assert cfg["train"]["max_steps"] == 5
    assert cfg["train"]["rho"] == 0.95
    assert cfg["synthetic"]["volume_fraction"] == 0.38
    assert cfg["metrics"]["wavelets"] == ["db1", "db2", "db3", "dmey", "bior2.4"]


def test_snakemake_and_the_cli_fill_the_same_defaults():
    from snakemake.utils import validate

    with open("config/config.yaml") as f:
        raw = yaml.safe_load(f)
    by_snakemake = dict(raw)
    validate(by_snakemake, str(cvr_config.SCHEMA_PATH))
    assert by_snakemake == cvr_config.load("config/config.yaml")


@pytest.mark.parametrize(
    ("config", "words"),
    [
        ({"train": {"max_steps": "many"}}, ["train.max_steps", "integer"]),
        ({"train": {"rho": 1.5}}, ["train.rho"]),
        ({"synthetic": {"variables": 40}}, ["synthetic.variables"]),
        ({"trian": {}}, ["trian"]),
        ({"render": {"image_size": 2.5}}, ["render.image_size"]),
        ({"model": {"preset": "unet"}}, ["model.preset"]),
    ],
)
def test_a_bad_key_is_named_in_one_sentence(config, words):
    with pytest.raises(CvrError) as err:
        cvr_config.load(config)
    message = str(err.value)
    assert all(w in message for w in words), message
    assert "\n" not in message


def test_numbers_yaml_1_1_reads_as_text_are_numbers(tmp_path):
    """PyYAML (and so Snakemake) reads 1e-3 and 1e35, with no dot, as text: where the schema wants a
    number they are the number, in a list too; text that is no number is still refused by key."""
    path = tmp_path / "overlay.yaml"
    path.write_text("encode:\n  max_abs_error: 1e-3\ninput:\n  missing_value: [1e35, -9999]\n"
                    "train:\n  max_steps: 2e3\n")  # fmt: skip
    assert yaml.safe_load(path.read_text())["encode"]["max_abs_error"] == "1e-3"  # what the reader gives
    cfg = cvr_config.load(path)
    assert cfg["encode"]["max_abs_error"] == 0.001 and isinstance(cfg["encode"]["max_abs_error"], float)
    assert cfg["input"]["missing_value"] == [1e35, -9999]
    assert cfg["train"]["max_steps"] == 2000 and isinstance(cfg["train"]["max_steps"], int)
    for bad, key in (({"encode": {"max_abs_error": "1e-3x"}}, "encode.max_abs_error"),
                     ({"train": {"max_steps": "2.5"}}, "train.max_steps"),
                     ({"input": {"missing_value": ["lots"]}}, "input.missing_value.0"),
                     ({"encode": {"max_abs_error": "1e400"}}, "encode.max_abs_error"),
                     ({"input": {"fill_value": "zero"}}, "input.fill_value must be a number or auto")):  # fmt: skip
        with pytest.raises(CvrError, match=key.replace(".", r"\.")):
            cvr_config.load(bad)


def test_missing_and_broken_config_files(tmp_path):
    with pytest.raises(CvrError, match="not found"):
        cvr_config.load(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("train: [unclosed\n")
    with pytest.raises(CvrError, match="not valid YAML"):
        cvr_config.load(bad)


def test_cli_gives_one_sentence_and_status_2_without_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  batch_size: lots\n")
    cases = [
        ["ingest", "--config", str(bad)],
        ["normalise", "--config", str(tmp_path / "missing.yaml")],
        ["decode", str(tmp_path / "missing.zarr"), "--out", str(tmp_path / "x.npy")],
        ["ingest", "--config", '{"synthetic": {"enabled": false}, "input": {"glob": "/nowhere/*.npy"}}'],
    ]
    for args in cases:
        proc = subprocess.run([sys.executable, "-m", "cvr.cli", *args], capture_output=True, text=True)
        assert proc.returncode == 2, (args, proc.stderr)
        assert "Traceback" not in proc.stderr
        lines = [line for line in proc.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("cvr: error:"), proc.stderr


def test_a_stage_gets_its_declared_sections_and_no_others():
    from cvr.config import STAGE_SECTIONS, for_stage

    cfg = cvr_config.load("config/config.yaml")
    schema = yaml.safe_load(cvr_config.SCHEMA_PATH.read_text())["properties"]
    for stage, sections in STAGE_SECTIONS.items():
        for entry in sections:
            section, _, key = entry.partition(".")
            assert section in schema and (not key or key in schema[section]["properties"]), (stage, entry)
        given = for_stage(cfg, stage)
        assert sorted(given) == sorted({e.partition(".")[0] for e in sections})
    filters = for_stage(cfg, "filters")
    assert list(filters["render"]) == ["filters"]  # so a camera change does not rerun the filter images
    with pytest.raises(KeyError, match="STAGE_SECTIONS"):
        filters["render"]["azimuth"]
    with pytest.raises(KeyError, match="does not give it"):
        for_stage(cfg, "normalise")["train"]


def test_the_rules_take_the_stage_sections_from_the_package():
    common = (Path(__file__).resolve().parents[1] / "workflow" / "rules" / "common.smk").read_text()
    assert "for_stage(config, stage)" in common and "STAGE_SECTIONS = {" not in common


def test_asyncio_s_own_tracebacks_stay_off_the_console(capsys):
    """zarr's reads are asyncio tasks: where one fails on a damaged store, the others' errors are
    logged by asyncio with a traceback when freed ("Task exception was never retrieved"), after
    cvr's one sentence. The console shows cvr's lines alone."""
    import logging

    from cvr.cli import main

    golden = Path(__file__).resolve().parent / "golden" / "latent_v8.zarr"
    assert main(["info", str(golden)]) == 0
    logging.getLogger("asyncio").error("Task exception was never retrieved")
    logging.getLogger("cvr").info("still here")
    err = capsys.readouterr().err
    assert "never retrieved" not in err and "cvr: still here" in err
