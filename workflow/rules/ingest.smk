rule ingest:
    """DICOM series -> HU volume with exact patient geometry (paper eq. 1-4, LPS mm)."""
    input:
        dicom_files,
    output:
        volume=f"{STD}/volume.nii.gz",
        geometry=f"{STD}/geometry.json",
    params:
        folder=lambda wc: vertebra(wc)["dicom"],
        series_uid=lambda wc: vertebra(wc).get("series_uid"),
        resample_uneven_slices=config.get("ingest", {}).get("resample_uneven_slices", False),
    log:
        "results/logs/ingest/{level}.log",
    benchmark:
        "results/benchmarks/ingest/{level}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 2  # processes decoding compressed (JPEG 2000) slices
    resources:
        mem_mb=2000,
        runtime=10,
    script:
        "../scripts/ingest.py"
