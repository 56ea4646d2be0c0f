rule train:
    input:
        raw=f"{DATA}/raw.zarr",
        stats=f"{DATA}/stats.json",
        start=[config["train"]["init_from"]] if config["train"]["init_from"] else [],
    output:
        model=f"{DATA}/model/model.pt",
        log_csv=f"{DATA}/model/train_log.csv",
        curve=report(
            f"{DATA}/model/training.png",
            caption="../report/training.rst",
            category="Training",
        ),
    params:
        config=stage_config("train"),
        cvr=CVR,
        out_dir=f"{DATA}/model",
    threads: workflow.cores
    resources:
        mem_mb=config["train"]["cache_mb"] + 3000,  # the slice pool, the model and the optimiser
    log:
        f"{DATA}/logs/train.log",
    shell:
        "CVR_CORES={threads} {params.cvr} --log-file {log:q} train --config {params.config:q} "
        "--raw {input.raw:q} --stats {input.stats:q} --out {params.out_dir:q}"
