from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.segment import segment

with rule_logging(snakemake.log[0]):
    segment(
        snakemake.input.roi,
        snakemake.output.binary,
        snakemake.output.multilevel,
        snakemake.output.mask,
        snakemake.output.table,
        snakemake.output.summary,
        level=snakemake.wildcards.level,
        label_map=snakemake.input.label_map[0] if snakemake.input.label_map else None,
        label=snakemake.params.label,
        crop_mm=snakemake.params.crop_mm,
        seed_mm=snakemake.params.seed_mm,
        resample_mm=snakemake.params.resample_mm,
        levels=snakemake.params.levels,
        bone_classes=snakemake.params.bone_classes,
        label_dilation_mm=snakemake.params.label_dilation_mm,
        strict=snakemake.params.strict,
        volume_path=snakemake.input.volume,
        prior=snakemake.params.prior,
        ingest=snakemake.params.ingest,
        threads=snakemake.threads,
    )
