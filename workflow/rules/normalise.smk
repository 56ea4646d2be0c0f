rule normalise:
    conda:
        "../envs/cvr.yaml"
    input:
        P["raw"],
    output:
        P["stats"],
    params:
        config=stage_config("normalise"),
        cvr=CVR,
    threads: workflow.cores
    log:
        log_of("normalise"),
    shell:
        "CVR_CORES={threads} {params.cvr} --log-file {log:q} normalise --config {params.config:q} "
        "--raw {input:q} --out {output:q}"
