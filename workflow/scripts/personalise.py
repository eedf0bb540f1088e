from vertebraflow.logs import rule_logging
from vertebraflow.stages import personalise

with rule_logging(snakemake.log[0]):
    personalise(
        snakemake.input.initial,
        snakemake.input.final,
        snakemake.input,
        snakemake.output,
        subject=snakemake.wildcards.subject,
        level=snakemake.wildcards.level,
        drift=snakemake.params.drift,
        kernel=snakemake.params.kernel,
        nugget=snakemake.params.nugget,
    )
