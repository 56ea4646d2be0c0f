# blocks: 1 scores every timestep in one job; more scores each block in its own job, then
# one job gathers the rows into the table, summary and plot.
if BLOCKS == 1:

    rule metrics:
        conda:
            "../envs/cvr.yaml"
        input:
            raw=P["raw"],
            stats=P["stats"],
            latent=P["latent"],
            model=P["model"],
        output:
            table=report(
                P["metrics_table"],
                caption="../report/metrics_table.rst",
                category="Metrics",
            ),
            summary=P["summary"],
            plot=report(
                P["psnr_plot"],
                caption="../report/psnr.rst",
                category="Metrics",
            ),
        params:
            config=stage_config("metrics"),
            cvr=CVR,
            out_dir=folder_of("summary"),
        threads: workflow.cores
        resources:
            mem_mb=mem_mb(2000, 4),
        log:
            log_of("metrics"),
        shell:
            "CVR_CORES={threads} {params.cvr} --log-file {log:q} metrics --config {params.config:q} "
            "--raw {input.raw:q} --stats {input.stats:q} --latent {input.latent:q} --model {input.model:q} "
            "--out {params.out_dir:q}"

else:

    rule metrics_block:
        conda:
            "../envs/cvr.yaml"
        input:
            raw=P["raw"],
            stats=P["stats"],
            latent=P["latent"],
        output:
            temp(P["metrics_block"]),
        params:
            config=stage_config("metrics"),
            cvr=CVR,
        threads: workflow.cores
        resources:
            mem_mb=mem_mb(2000, 4),
        log:
            log_of("metrics_block{block}"),
        shell:
            "CVR_CORES={threads} {params.cvr} --log-file {log:q} metrics --config {params.config:q} --raw {input.raw:q} "
            "--stats {input.stats:q} --latent {input.latent:q} --block {wildcards.block} --out {output:q}"

    rule metrics:
        conda:
            "../envs/cvr.yaml"
        input:
            raw=P["raw"],
            stats=P["stats"],
            latent=P["latent"],
            model=P["model"],
            blocks=expand(P["metrics_block"], block=range(BLOCKS)),
        output:
            table=report(
                P["metrics_table"],
                caption="../report/metrics_table.rst",
                category="Metrics",
            ),
            summary=P["summary"],
            plot=report(
                P["psnr_plot"],
                caption="../report/psnr.rst",
                category="Metrics",
            ),
        params:
            config=stage_config("metrics"),
            cvr=CVR,
            out_dir=folder_of("summary"),
        resources:
            mem_mb=mem_mb(2000, 1),
        log:
            log_of("metrics"),
        shell:
            "{params.cvr} --log-file {log:q} metrics --config {params.config:q} --raw {input.raw:q} --stats {input.stats:q} "
            "--latent {input.latent:q} --model {input.model:q} --gather {input.blocks:q} --out {params.out_dir:q}"


rule curve:
    conda:
        "../envs/cvr.yaml"
    input:
        raw=P["raw"],
        stats=P["stats"],
        latent=P["latent"],
    output:
        table=P["curve_table"],
        points=P["curve"],
        plot=report(
            P["curve_plot"],
            caption="../report/rate_distortion.rst",
            category="Metrics",
        ),
    params:
        config=stage_config("metrics"),
        cvr=CVR,
        out_dir=folder_of("points"),
    threads: workflow.cores
    log:
        log_of("curve"),
    shell:
        "CVR_CORES={threads} {params.cvr} --log-file {log:q} metrics --curve --config {params.config:q} "
        "--raw {input.raw:q} --stats {input.stats:q} --latent {input.latent:q} --out {params.out_dir:q}"
