rule render:
    conda:
        "../envs/cvr.yaml"
    input:
        latent=P["latent"],
        transfer_function=transfer_function(),
    output:
        previews=report(
            directory(P["previews"]),
            patterns=["{name}.png"],
            caption="../report/previews.rst",
            category="Rendering",
        ),
    params:
        config=stage_config("render"),
        cvr=CVR,
    threads: workflow.cores
    log:
        log_of("render"),
    shell:
        "CVR_CORES={threads} {params.cvr} --log-file {log:q} render --no-comparison --config {params.config:q} "
        "--latent {input.latent:q} --out {output.previews:q}"


# the paper's Fig. 6: it shows the best wavelet, so it follows the metrics, not the previews
rule comparison:
    conda:
        "../envs/cvr.yaml"
    input:
        raw=P["raw"],
        stats=P["stats"],
        latent=P["latent"],
        summary=P["summary"],
        transfer_function=transfer_function(),
    output:
        comparison=report(
            P["comparison"],
            caption="../report/comparison.rst",
            category="Rendering",
        ),
    params:
        config=stage_config("comparison"),
        cvr=CVR,
    log:
        log_of("comparison"),
    shell:
        "{params.cvr} --log-file {log:q} render --comparison-only --config {params.config:q} "
        "--latent {input.latent:q} --raw {input.raw:q} --stats {input.stats:q} --summary {input.summary:q} "
        "--comparison {output.comparison:q}"


# time: one GIF per variable over the timesteps, decoded from latent.zarr
rule animation:
    conda:
        "../envs/cvr.yaml"
    input:
        latent=P["latent"],
        transfer_function=transfer_function(),
    output:
        animations=report(
            directory(P["animations"]),
            patterns=["{name}.gif"],
            caption="../report/animations.rst",
            category="Rendering",
        ),
    params:
        config=stage_config("render"),
        cvr=CVR,
    threads: workflow.cores
    log:
        log_of("animation"),
    shell:
        "CVR_CORES={threads} {params.cvr} --log-file {log:q} render --animation --config {params.config:q} "
        "--latent {input.latent:q} --out {output.animations:q}"


# the paper's Fig. 7: what the encoder's first convolution layers respond to
rule filters:
    conda:
        "../envs/cvr.yaml"
    input:
        model=P["model"],
    output:
        filters=report(
            directory(P["filters"]),
            patterns=["{name}.png"],
            caption="../report/filters.rst",
            category="Model",
        ),
    params:
        config=stage_config("filters"),
        cvr=CVR,
    threads: workflow.cores
    log:
        log_of("filters"),
    shell:
        "CVR_CORES={threads} {params.cvr} --log-file {log:q} filters --config {params.config:q} "
        "--model {input.model:q} --out {output.filters:q}"
