# blocks: 1 encodes in one job; more scatters the timesteps over that many jobs (one SLURM
# job each), after one rate-control job, then gathers them into latent.zarr.
if BLOCKS == 1:

    rule encode:
        input:
            raw=f"{DATA}/raw.zarr",
            stats=f"{DATA}/stats.json",
            model=f"{DATA}/model/model.pt",
        output:
            directory(f"{DATA}/latent.zarr"),
        params:
            config=stage_config("encode"),
            cvr=CVR,
        threads: workflow.cores
        resources:
            mem_mb=mem_mb(2000, 4),
        log:
            f"{DATA}/logs/encode.log",
        shell:
            "CVR_CORES={threads} {params.cvr} --log-file {log:q} encode --config {params.config:q} "
            "--raw {input.raw:q} --stats {input.stats:q} --model {input.model:q} --out {output:q}"

else:

    rule encode_plan:
        input:
            raw=f"{DATA}/raw.zarr",
            stats=f"{DATA}/stats.json",
            model=f"{DATA}/model/model.pt",
        output:
            f"{DATA}/encode/plan.json",
        params:
            config=stage_config("encode"),
            cvr=CVR,
        threads: workflow.cores
        resources:
            mem_mb=mem_mb(2000, 2),
        log:
            f"{DATA}/logs/encode_plan.log",
        shell:
            "CVR_CORES={threads} {params.cvr} --log-file {log:q} encode --plan-only --config {params.config:q} "
            "--raw {input.raw:q} --stats {input.stats:q} --model {input.model:q} --out {output:q}"

    rule encode_block:
        input:
            raw=f"{DATA}/raw.zarr",
            stats=f"{DATA}/stats.json",
            model=f"{DATA}/model/model.pt",
            plan=f"{DATA}/encode/plan.json",
        output:
            temp(directory(f"{DATA}/encode/block{{block}}.zarr")),
        params:
            config=stage_config("encode"),
            cvr=CVR,
        threads: workflow.cores
        resources:
            mem_mb=mem_mb(2000, 4),
        log:
            f"{DATA}/logs/encode_block{{block}}.log",
        shell:
            "CVR_CORES={threads} {params.cvr} --log-file {log:q} encode --config {params.config:q} "
            "--raw {input.raw:q} --stats {input.stats:q} --model {input.model:q} --plan {input.plan:q} "
            "--block {wildcards.block} --out {output:q}"

    rule encode_gather:
        input:
            raw=f"{DATA}/raw.zarr",
            stats=f"{DATA}/stats.json",
            model=f"{DATA}/model/model.pt",
            plan=f"{DATA}/encode/plan.json",
            blocks=expand(f"{DATA}/encode/block{{block}}.zarr", block=range(BLOCKS)),
        output:
            directory(f"{DATA}/latent.zarr"),
        params:
            config=stage_config("encode"),
            cvr=CVR,
        resources:
            mem_mb=mem_mb(2000, 1),
        log:
            f"{DATA}/logs/encode_gather.log",
        shell:
            "{params.cvr} --log-file {log:q} encode --config {params.config:q} --raw {input.raw:q} --stats {input.stats:q} "
            "--model {input.model:q} --plan {input.plan:q} --gather {input.blocks:q} --out {output:q}"
