from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.segment import make_roi

with rule_logging(snakemake.log[0]):
    make_roi(
        snakemake.input.volume,
        snakemake.output.roi,
        label_map=snakemake.input.label_map[0] if snakemake.input.label_map else None,
        label=snakemake.params.label,
        crop_mm=snakemake.params.crop_mm,
        margin_mm=snakemake.params.margin_mm,
    )
