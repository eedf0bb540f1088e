from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.personalise import personalise_subject

levels = snakemake.params.levels
inp, out = snakemake.input, snakemake.output
with rule_logging(snakemake.log[0]):
    personalise_subject(
        snakemake.wildcards.subject,
        levels,
        {lv: {"initial": inp.initial[i], "surface": inp.surface[i], "decimated": inp.decimated[i],
              "tets": inp.tets[i]} for i, lv in enumerate(levels)},
        snakemake.params.sources,
        vertebrae=out.vertebrae, deformation=out.deformation, vtm=out.vtm, ply=out.ply, png=out.png,
        indices=out.indices,
        drift=snakemake.params.drift,
        kernel=snakemake.params.kernel,
        nugget=snakemake.params.nugget,
        prealign=snakemake.params.prealign,
    )
