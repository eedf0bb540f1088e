from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.mesh import decimate

with rule_logging(snakemake.log[0]):
    decimate(
        snakemake.input.mesh,
        snakemake.output.mesh,
        snakemake.output.stats,
        target_vertices=snakemake.params.target_vertices,
    )
