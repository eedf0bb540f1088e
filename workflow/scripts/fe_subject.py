from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.export import fe_subject

levels = snakemake.params.levels
with rule_logging(snakemake.log[0]):
    fe_subject(
        snakemake.wildcards.subject,
        levels,
        snakemake.params.vertebrae,
        dict(zip(levels, snakemake.input.materials)),
        inp=snakemake.output.get("inp"),
        msh=snakemake.output.get("msh"),
        feb=snakemake.output.get("feb"),
        materials=snakemake.output.materials,
        material=snakemake.params.material,
        discs_dir=snakemake.input.discs[0] if snakemake.input.discs else None,
        disc_material=snakemake.params.disc_material,
        control_points=snakemake.params.sources,
        axes=snakemake.output.axes,
    )
