rule train:
    conda:
        "../envs/cvr.yaml"
    input:
        raw=P["raw"],
        stats=P["stats"],
        start=[config["train"]["init_from"]] if config["train"]["init_from"] else [],
    output:
        model=P["model"],
        log_csv=P["train_log"],
        curve=report(
            P["training_plot"],
            caption="../report/training.rst",
            category="Training",
        ),
    params:
        config=stage_config("train"),
        cvr=CVR,
        out_dir=folder_of("model"),
    threads: workflow.cores
    resources:
        mem_mb=config["train"]["cache_mb"] + 3000,  # the slice pool, the model and the optimiser
    log:
        log_of("train"),
    shell:
        "CVR_CORES={threads} {params.cvr} --log-file {log:q} train --config {params.config:q} "
        "--raw {input.raw:q} --stats {input.stats:q} --out {params.out_dir:q}"
