from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.mesh import cdt

with rule_logging(snakemake.log[0]):
    cdt(
        snakemake.input.mask,
        snakemake.output.tets,
        snakemake.output.surface,
        snakemake.output.stats,
        poisson_depth=snakemake.params.poisson_depth,
        edge_length_mm=snakemake.params.edge_length_mm,
        quality=snakemake.params.quality,
        engine=snakemake.params.engine,
    )
