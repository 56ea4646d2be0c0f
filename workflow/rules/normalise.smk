rule normalise:
    input:
        f"{DATA}/raw.zarr",
    output:
        f"{DATA}/stats.json",
    params:
        config=stage_config("normalise"),
    threads: workflow.cores
    log:
        f"{DATA}/logs/normalise.log",
    shell:
        "CVR_CORES={threads} {CVR} --log-file {log} normalise --config {params.config:q} "
        "--raw {input} --out {output}"
