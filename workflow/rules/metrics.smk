# blocks: 1 scores every timestep in one job; more scores each block in its own job, then
# one job gathers the rows into the table, summary and plot.
if BLOCKS == 1:

    rule metrics:
        input:
            raw=f"{DATA}/raw.zarr",
            stats=f"{DATA}/stats.json",
            latent=f"{DATA}/latent.zarr",
        output:
            table=report(
                f"{DATA}/metrics/metrics.csv",
                caption="../report/metrics_table.rst",
                category="Metrics",
            ),
            summary=f"{DATA}/metrics/summary.json",
            plot=report(
                f"{DATA}/metrics/psnr.png",
                caption="../report/psnr.rst",
                category="Metrics",
            ),
        params:
            config=stage_config("metrics"),
            cvr=CVR,
            out_dir=f"{DATA}/metrics",
        threads: workflow.cores
        resources:
            mem_mb=mem_mb(2000, 4),
        log:
            f"{DATA}/logs/metrics.log",
        shell:
            "CVR_CORES={threads} {params.cvr} --log-file {log:q} metrics --config {params.config:q} "
            "--raw {input.raw:q} --stats {input.stats:q} --latent {input.latent:q} --out {params.out_dir:q}"

else:

    rule metrics_block:
        input:
            raw=f"{DATA}/raw.zarr",
            stats=f"{DATA}/stats.json",
            latent=f"{DATA}/latent.zarr",
        output:
            temp(f"{DATA}/metrics/blocks/block{{block}}.json"),
        params:
            config=stage_config("metrics"),
            cvr=CVR,
            out_dir=f"{DATA}/metrics",
        threads: workflow.cores
        resources:
            mem_mb=mem_mb(2000, 4),
        log:
            f"{DATA}/logs/metrics_block{{block}}.log",
        shell:
            "CVR_CORES={threads} {params.cvr} --log-file {log:q} metrics --config {params.config:q} --raw {input.raw:q} "
            "--stats {input.stats:q} --latent {input.latent:q} --block {wildcards.block} --out {output:q}"

    rule metrics:
        input:
            raw=f"{DATA}/raw.zarr",
            stats=f"{DATA}/stats.json",
            latent=f"{DATA}/latent.zarr",
            blocks=expand(f"{DATA}/metrics/blocks/block{{block}}.json", block=range(BLOCKS)),
        output:
            table=report(
                f"{DATA}/metrics/metrics.csv",
                caption="../report/metrics_table.rst",
                category="Metrics",
            ),
            summary=f"{DATA}/metrics/summary.json",
            plot=report(
                f"{DATA}/metrics/psnr.png",
                caption="../report/psnr.rst",
                category="Metrics",
            ),
        params:
            config=stage_config("metrics"),
            cvr=CVR,
            out_dir=f"{DATA}/metrics",
        resources:
            mem_mb=mem_mb(2000, 1),
        log:
            f"{DATA}/logs/metrics.log",
        shell:
            "{params.cvr} --log-file {log:q} metrics --config {params.config:q} --raw {input.raw:q} --stats {input.stats:q} "
            "--latent {input.latent:q} --gather {input.blocks:q} --out {params.out_dir:q}"


rule curve:
    input:
        raw=f"{DATA}/raw.zarr",
        stats=f"{DATA}/stats.json",
        latent=f"{DATA}/latent.zarr",
    output:
        table=f"{DATA}/metrics/rate_distortion.csv",
        points=f"{DATA}/metrics/rate_distortion.json",
        plot=report(
            f"{DATA}/metrics/rate_distortion.png",
            caption="../report/rate_distortion.rst",
            category="Metrics",
        ),
    params:
        config=stage_config("metrics"),
        cvr=CVR,
        out_dir=f"{DATA}/metrics",
    threads: workflow.cores
    log:
        f"{DATA}/logs/curve.log",
    shell:
        "CVR_CORES={threads} {params.cvr} --log-file {log:q} metrics --curve --config {params.config:q} "
        "--raw {input.raw:q} --stats {input.stats:q} --latent {input.latent:q} --out {params.out_dir:q}"
