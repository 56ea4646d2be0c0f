rule report:
    input:
        f"{DATA}/metrics/summary.json",
        f"{DATA}/metrics/psnr.png",
        f"{DATA}/metrics/rate_distortion.json",
        f"{DATA}/metrics/rate_distortion.png",
        f"{DATA}/comparison.png",
        f"{DATA}/previews",
        f"{DATA}/animations",
        f"{DATA}/filters",
        f"{DATA}/model/training.png",
    output:
        f"{DATA}/report.html",
    params:
        config=stage_config("report"),
        cvr=CVR,
    log:
        f"{DATA}/logs/report.log",
    shell:
        "{params.cvr} --log-file {log:q} report --config {params.config:q} --out {output:q}"
