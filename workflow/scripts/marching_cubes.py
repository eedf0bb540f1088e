from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.mesh import marching_cubes

with rule_logging(snakemake.log[0]):
    marching_cubes(
        snakemake.input.mask,
        snakemake.output.mesh,
        snakemake.output.stats,
        smoothing_iterations=snakemake.params.smoothing_iterations,
        passband=snakemake.params.passband,
        threads=snakemake.threads,
        level=snakemake.wildcards.level,
        strict=snakemake.params.strict,
    )
