from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.export import viewer_standard

inp = snakemake.input
with rule_logging(snakemake.log[0]):
    viewer_standard(snakemake.wildcards.level, inp.mc, inp.cdt, inp.decimated, inp.landmarks, snakemake.output[0])
