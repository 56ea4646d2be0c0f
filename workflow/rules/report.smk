rule report:
    conda:
        "../envs/cvr.yaml"
    input:
        P["summary"],
        P["psnr_plot"],
        P["curve"],
        P["curve_plot"],
        P["comparison"],
        P["previews"],
        P["animations"],
        P["filters"],
        P["training_plot"],
    output:
        P["report"],
    params:
        config=stage_config("report"),
        cvr=CVR,
    log:
        log_of("report"),
    shell:
        "{params.cvr} --log-file {log:q} report --config {params.config:q} --out {output:q}"
