from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.personalise import control_points

with rule_logging(snakemake.log[0]):
    control_points(
        snakemake.input.mask,
        snakemake.input.mesh,
        snakemake.output.csv,
        snakemake.output.mrk,
        override=snakemake.input.override[0] if snakemake.input.override else None,
        level=snakemake.wildcards.level,
    )
