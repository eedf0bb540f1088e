from vertebraflow.logs import rule_logging
from vertebraflow.stages import stack_spine

with rule_logging(snakemake.log[0]):
    stack_spine(
        snakemake.wildcards.subject,
        snakemake.params.levels,
        snakemake.input.decimated,
        snakemake.input.surfaces,
        snakemake.input.control_points,
        snakemake.output,
    )
