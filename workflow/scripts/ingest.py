from vertebraflow.logs import rule_logging
from vertebraflow.stages import ingest

with rule_logging(snakemake.log[0]):
    ingest(
        snakemake.params.folder,
        snakemake.output.volume,
        snakemake.output.geometry,
        series_uid=snakemake.params.series_uid,
        resample_uneven_slices=snakemake.params.resample_uneven_slices,
        threads=snakemake.threads,
    )
