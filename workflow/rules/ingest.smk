rule ingest:
    """DICOM series -> HU volume with exact patient geometry (paper eq. 1-4, LPS mm)."""
    input:
        dicom_files,
    output:
        volume=f"{STD}/volume.nii.gz",
        geometry=f"{STD}/geometry.json",
    params:
        folder=sheet_value("dicom"),
        series_uid=sheet_value("series_uid"),
        resample_uneven_slices=config["ingest"]["resample_uneven_slices"],
        correct_gantry_tilt=config["ingest"]["correct_gantry_tilt"],
        keep_series_description=config["ingest"]["keep_series_description"],
        max_slice_mb=config["ingest"]["max_slice_mb"],
        max_series_mb=config["ingest"]["max_series_mb"],
    log:
        "results/logs/ingest/{level}.log",
    benchmark:
        "results/benchmarks/ingest/{level}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 2  # processes decoding compressed (JPEG 2000) slices
    resources:
        mem_mb=ingest_mem_mb,  # 2000 MB, more for a series above ~150 MB of files
        runtime=10,
    script:
        "../scripts/ingest.py"
