from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.export import fe_standard

with rule_logging(snakemake.log[0]):
    fe_standard(
        snakemake.wildcards.level,
        snakemake.input.tets,
        snakemake.input.volume,
        snakemake.output.material,
        inp=snakemake.output.get("inp"),
        msh=snakemake.output.get("msh"),
        feb=snakemake.output.get("feb"),
        materials=snakemake.output.materials,
        material=snakemake.params.material,
        landmarks=snakemake.input.landmarks,
        axes=snakemake.output.axes,
        compression_inp=snakemake.output.compression_inp,
        compression_feb=snakemake.output.get("compression_feb"),
        displacement_mm=snakemake.params.displacement_mm,
    )
