from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.mesh import render_standard

with rule_logging(snakemake.log[0]):
    render_standard(
        snakemake.wildcards.level,
        snakemake.input.mc,
        snakemake.input.cdt,
        snakemake.input.decimated,
        snakemake.output[0],
    )
