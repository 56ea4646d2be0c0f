rule render:
    input:
        latent=f"{DATA}/latent.zarr",
        transfer_function=transfer_function(),
    output:
        previews=report(
            directory(f"{DATA}/previews"),
            patterns=["{name}.png"],
            caption="../report/previews.rst",
            category="Rendering",
        ),
    params:
        config=stage_config("render"),
    threads: workflow.cores
    log:
        f"{DATA}/logs/render.log",
    shell:
        "CVR_CORES={threads} {CVR} --log-file {log} render --no-comparison --config {params.config:q} "
        "--latent {input.latent} --out {output.previews}"


# the paper's Fig. 6: it shows the best wavelet, so it follows the metrics, not the previews
rule comparison:
    input:
        raw=f"{DATA}/raw.zarr",
        stats=f"{DATA}/stats.json",
        latent=f"{DATA}/latent.zarr",
        summary=f"{DATA}/metrics/summary.json",
        transfer_function=transfer_function(),
    output:
        comparison=report(
            f"{DATA}/comparison.png",
            caption="../report/comparison.rst",
            category="Rendering",
        ),
    params:
        config=stage_config("comparison"),
    log:
        f"{DATA}/logs/comparison.log",
    shell:
        "{CVR} --log-file {log} render --comparison-only --config {params.config:q} "
        "--latent {input.latent} --raw {input.raw} --stats {input.stats} --summary {input.summary} "
        "--comparison {output.comparison}"


# time: one GIF per variable over the timesteps, decoded from latent.zarr
rule animation:
    input:
        latent=f"{DATA}/latent.zarr",
        transfer_function=transfer_function(),
    output:
        animations=report(
            directory(f"{DATA}/animations"),
            patterns=["{name}.gif"],
            caption="../report/animations.rst",
            category="Rendering",
        ),
    params:
        config=stage_config("render"),
    threads: workflow.cores
    log:
        f"{DATA}/logs/animation.log",
    shell:
        "CVR_CORES={threads} {CVR} --log-file {log} render --animation --config {params.config:q} "
        "--latent {input.latent} --out {output.animations}"


# the paper's Fig. 7: what the encoder's first convolution layers respond to
rule filters:
    input:
        model=f"{DATA}/model/model.pt",
    output:
        filters=report(
            directory(f"{DATA}/filters"),
            patterns=["{name}.png"],
            caption="../report/filters.rst",
            category="Model",
        ),
    params:
        config=stage_config("filters"),
    threads: workflow.cores
    log:
        f"{DATA}/logs/filters.log",
    shell:
        "CVR_CORES={threads} {CVR} --log-file {log} filters --config {params.config:q} "
        "--model {input.model} --out {output.filters}"
