from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages import deformation_table

with rule_logging(snakemake.log[0]):
    deformation_table(list(snakemake.input), snakemake.output[0])
