from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.tables import tables

with rule_logging(snakemake.log[0]):
    tables(
        levels=snakemake.params.levels,
        sidecars={name: list(snakemake.input[name]) for name in
                  ("geometry", "segmentation", "mc", "cdt", "decimated", "comparison")},
        mesh_comparison=snakemake.output.mesh_comparison,
        segmentation=snakemake.output.segmentation,
    )
