from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.mesh import compare_meshes

with rule_logging(snakemake.log[0]):
    compare_meshes(snakemake.input.mc, snakemake.input.cdt, snakemake.output[0])
