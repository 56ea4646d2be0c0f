rule normalise:
    input:
        f"{DATA}/raw.zarr",
    output:
        f"{DATA}/stats.json",
    params:
        config=stage_config("normalise"),
        cvr=CVR,
    threads: workflow.cores
    log:
        f"{DATA}/logs/normalise.log",
    shell:
        "CVR_CORES={threads} {params.cvr} --log-file {log:q} normalise --config {params.config:q} "
        "--raw {input:q} --out {output:q}"
