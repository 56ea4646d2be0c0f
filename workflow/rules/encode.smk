rule encode:
    input:
        raw=f"{DATA}/raw.zarr",
        stats=f"{DATA}/stats.json",
        model=f"{DATA}/model/model.pt",
    output:
        directory(f"{DATA}/latent.zarr"),
    params:
        config=stage_config("encode"),
    threads: workflow.cores
    log:
        f"{DATA}/logs/encode.log",
    shell:
        "CVR_CORES={threads} {CVR} --log-file {log} encode --config {params.config:q} "
        "--raw {input.raw} --stats {input.stats} --model {input.model} --out {output}"
