# blocks: 1 encodes in one job; more scatters the timesteps over that many jobs (one SLURM
# job each), after one rate-control job, then gathers them into latent.zarr.
if BLOCKS == 1:

    rule encode:
        conda:
            "../envs/cvr.yaml"
        input:
            raw=P["raw"],
            stats=P["stats"],
            model=P["model"],
        output:
            directory(P["latent"]),
        params:
            config=stage_config("encode"),
            cvr=CVR,
        threads: workflow.cores
        resources:
            mem_mb=mem_mb(2000, 4),
        log:
            log_of("encode"),
        shell:
            "CVR_CORES={threads} {params.cvr} --log-file {log:q} encode --config {params.config:q} "
            "--raw {input.raw:q} --stats {input.stats:q} --model {input.model:q} --out {output:q}"

else:

    rule encode_plan:
        conda:
            "../envs/cvr.yaml"
        input:
            raw=P["raw"],
            stats=P["stats"],
            model=P["model"],
        output:
            P["encode_plan"],
        params:
            config=stage_config("encode"),
            cvr=CVR,
        threads: workflow.cores
        resources:
            mem_mb=mem_mb(2000, 2),
        log:
            log_of("encode_plan"),
        shell:
            "CVR_CORES={threads} {params.cvr} --log-file {log:q} encode --plan-only --config {params.config:q} "
            "--raw {input.raw:q} --stats {input.stats:q} --model {input.model:q} --out {output:q}"

    rule encode_block:
        conda:
            "../envs/cvr.yaml"
        input:
            raw=P["raw"],
            stats=P["stats"],
            model=P["model"],
            plan=P["encode_plan"],
        output:
            temp(directory(P["encode_block"])),
        params:
            config=stage_config("encode"),
            cvr=CVR,
        threads: workflow.cores
        resources:
            mem_mb=mem_mb(2000, 4),
        log:
            log_of("encode_block{block}"),
        shell:
            "CVR_CORES={threads} {params.cvr} --log-file {log:q} encode --config {params.config:q} "
            "--raw {input.raw:q} --stats {input.stats:q} --model {input.model:q} --plan {input.plan:q} "
            "--block {wildcards.block} --out {output:q}"

    rule encode_gather:
        conda:
            "../envs/cvr.yaml"
        input:
            raw=P["raw"],
            stats=P["stats"],
            model=P["model"],
            plan=P["encode_plan"],
            blocks=expand(P["encode_block"], block=range(BLOCKS)),
        output:
            directory(P["latent"]),
        params:
            config=stage_config("encode"),
            cvr=CVR,
        resources:
            mem_mb=mem_mb(2000, 1),
        log:
            log_of("encode_gather"),
        shell:
            "{params.cvr} --log-file {log:q} encode --config {params.config:q} --raw {input.raw:q} --stats {input.stats:q} "
            "--model {input.model:q} --plan {input.plan:q} --gather {input.blocks:q} --out {output:q}"
