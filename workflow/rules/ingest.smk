rule synth:
    output:
        directory(f"{DATA}/input"),
    params:
        config=stage_config("synth"),
        cvr=CVR,
    log:
        f"{DATA}/logs/synth.log",
    shell:
        "{params.cvr} --log-file {log:q} synth --config {params.config:q} --out {output:q}"


rule ingest:
    input:
        ingest_input,
    output:
        directory(f"{DATA}/raw.zarr"),
    params:
        config=stage_config("ingest"),
        cvr=CVR,
    threads: workflow.cores
    resources:
        mem_mb=mem_mb(2000, 8),
    log:
        f"{DATA}/logs/ingest.log",
    shell:
        "CVR_CORES={threads} {params.cvr} --log-file {log:q} ingest --config {params.config:q} --out {output:q}"
