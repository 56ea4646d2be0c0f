rule synth:
    output:
        directory(f"{DATA}/input"),
    params:
        config=stage_config("synth"),
    log:
        f"{DATA}/logs/synth.log",
    shell:
        "{CVR} --log-file {log} synth --config {params.config:q} --out {output}"


rule ingest:
    input:
        ingest_input,
    output:
        directory(f"{DATA}/raw.zarr"),
    params:
        config=stage_config("ingest"),
    threads: workflow.cores
    resources:
        mem_mb=mem_mb(2000, 8),
    log:
        f"{DATA}/logs/ingest.log",
    shell:
        "CVR_CORES={threads} {CVR} --log-file {log} ingest --config {params.config:q} --out {output}"
