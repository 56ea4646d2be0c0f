# cvr: compressed volume rendering. The stages are in workflow/rules/, one file each.
from snakemake.utils import min_version, validate

min_version("9.0")


configfile: "config/config.yaml"


report: "workflow/report/workflow.rst"


validate(config, "workflow/schemas/config.schema.yaml")


include: "workflow/rules/common.smk"


rule all:
    input:
        f"{DATA}/report.html",
    default_target: True


include: "workflow/rules/ingest.smk"
include: "workflow/rules/normalise.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/encode.smk"
include: "workflow/rules/metrics.smk"
include: "workflow/rules/render.smk"
include: "workflow/rules/report.smk"
