# cvr: compressed volume rendering. The stages are in workflow/rules/, one file each.
import sys

from snakemake.utils import min_version, validate

from cvr.config import validate as cvr_validate
from cvr.errors import CvrError

min_version("9.0")


configfile: "config/config.yaml"


report: "workflow/report/workflow.rst"


# With --software-deployment-method conda apptainer, each job's conda environment
# (workflow/envs/cvr.yaml) is built and run inside this image: a pinned conda-forge base, the
# same on every node. Without apptainer among the methods, Snakemake ignores it.
container: "docker://condaforge/miniforge3:24.7.1-2"


try:  # one sentence naming the file and key, as the cvr command gives
    cvr_validate(config, " + ".join(str(f) for f in workflow.configfiles) or "config")
except CvrError as e:
    sys.exit(f"cvr: error: {e}")
validate(config, "workflow/schemas/config.schema.yaml")


include: "workflow/rules/common.smk"


if not config["overwrite"]:  # before Snakemake deletes any output to rerun its job
    try:
        check_dag_outputs(layout.paths(config), skip=("logs",) if config["synthetic"]["enabled"] else ("logs", "input"))
    except CvrError as e:
        sys.exit(f"cvr: error: {e}")


rule all:
    input:
        P["report"],
    default_target: True


include: "workflow/rules/ingest.smk"
include: "workflow/rules/normalise.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/encode.smk"
include: "workflow/rules/metrics.smk"
include: "workflow/rules/render.smk"
include: "workflow/rules/report.smk"
