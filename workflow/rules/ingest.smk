rule synth:
    conda:
        "../envs/cvr.yaml"
    output:
        directory(P["input"]),
    params:
        config=stage_config("synth"),
        cvr=CVR,
    log:
        log_of("synth"),
    shell:
        "{params.cvr} --log-file {log:q} synth --config {params.config:q} --out {output:q}"


rule ingest:
    conda:
        "../envs/cvr.yaml"
    input:
        ingest_input,
    output:
        directory(P["raw"]),
    params:
        config=stage_config("ingest"),
        cvr=CVR,
    threads: workflow.cores
    resources:
        mem_mb=mem_mb(2000, 8),
    log:
        log_of("ingest"),
    shell:
        "CVR_CORES={threads} {params.cvr} --log-file {log:q} ingest --config {params.config:q} --out {output:q}"
