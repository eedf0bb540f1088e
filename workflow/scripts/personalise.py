from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages import personalise_subject

levels = snakemake.params.levels
inp = snakemake.input
with rule_logging(snakemake.log[0]):
    personalise_subject(
        snakemake.wildcards.subject,
        levels,
        {lv: {"initial": inp.initial[i], "surface": inp.surface[i], "decimated": inp.decimated[i],
              "tets": inp.tets[i]} for i, lv in enumerate(levels)},
        dict(zip(levels, inp.final)),
        snakemake.output,
        drift=snakemake.params.drift,
        kernel=snakemake.params.kernel,
        nugget=snakemake.params.nugget,
        prealign=snakemake.params.prealign,
    )
