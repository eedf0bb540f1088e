from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.ingest import ingest

with rule_logging(snakemake.log[0]):
    ingest(
        snakemake.params.folder,
        snakemake.output.volume,
        snakemake.output.geometry,
        series_uid=snakemake.params.series_uid,
        resample_uneven_slices=snakemake.params.resample_uneven_slices,
        threads=snakemake.threads,
        correct_gantry_tilt=snakemake.params.correct_gantry_tilt,
        keep_series_description=snakemake.params.keep_series_description,
        max_slice_mb=snakemake.params.max_slice_mb,
        max_series_mb=snakemake.params.max_series_mb,
        memory_mb=snakemake.resources.mem_mb,
    )
