from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages import fe_standard

with rule_logging(snakemake.log[0]):
    fe_standard(
        snakemake.wildcards.level,
        snakemake.input.tets,
        snakemake.input.volume,
        snakemake.output.material,
        snakemake.output,
        material=snakemake.params.material,
    )
