from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.export import viewer_subject

levels = snakemake.params.levels
with rule_logging(snakemake.log[0]):
    viewer_subject(
        snakemake.wildcards.subject,
        levels,
        snakemake.params.vertebrae,
        snakemake.params.sources,
        snakemake.output[0],
        discs_dir=snakemake.input.discs[0] if snakemake.input.discs else None,
    )
