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
    threads: workflow.cores
    log:
        f"{DATA}/logs/metrics.log",
    shell:
        "CVR_CORES={threads} {CVR} --log-file {log} metrics --config {params.config:q} "
        "--raw {input.raw} --stats {input.stats} --latent {input.latent} --out $(dirname {output.summary})"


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
    threads: workflow.cores
    log:
        f"{DATA}/logs/curve.log",
    shell:
        "CVR_CORES={threads} {CVR} --log-file {log} metrics --curve --config {params.config:q} "
        "--raw {input.raw} --stats {input.stats} --latent {input.latent} --out $(dirname {output.points})"
