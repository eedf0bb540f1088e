from vertebraflow.logs import rule_logging
from vertebraflow.stages import segment

with rule_logging(snakemake.log[0]):
    segment(
        snakemake.input.roi,
        snakemake.output,
        level=snakemake.wildcards.level,
        label_map=snakemake.input.label_map[0] if snakemake.input.label_map else None,
        label=snakemake.params.label,
        resample_mm=snakemake.params.resample_mm,
        levels=snakemake.params.levels,
        bone_classes=snakemake.params.bone_classes,
        label_dilation_mm=snakemake.params.label_dilation_mm,
    )
