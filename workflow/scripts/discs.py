from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.discs import discs_subject

levels = snakemake.params.levels
with rule_logging(snakemake.log[0]):
    discs_subject(
        snakemake.wildcards.subject,
        levels,
        snakemake.params.vertebrae,
        snakemake.params.sources,
        discs_dir=snakemake.output.discs,
        table=snakemake.output.table,
        png=snakemake.output.png,
        **snakemake.params.disc,
    )
