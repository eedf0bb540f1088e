rule roi:
    """Crop around one vertebra (label box + margin, the sheet's crop box, or the whole scan), native grid."""
    input:
        volume=f"{STD}/volume.nii.gz",
        label_map=label_map,
    output:
        roi=f"{STD}/roi.nii.gz",
    params:
        label=sheet_value("label"),
        crop_mm=sheet_value("crop_mm"),
        margin_mm=config["roi"]["margin_mm"],
    log:
        "results/logs/roi/{level}.log",
    benchmark:
        "results/benchmarks/roi/{level}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    script:
        "../scripts/roi.py"


rule segment:
    """Binary and multilevel Otsu masks, the isolated vertebra (quality-flagged), Dice and areas; crop-box and
    whole-scan rows with the shape prior of config segmentation.prior."""
    input:
        roi=f"{STD}/roi.nii.gz",
        label_map=label_map,
        volume=f"{STD}/volume.nii.gz",
        prior=shape_prior_files,
    output:
        binary=f"{STD}/mask_binary.nii.gz",
        multilevel=f"{STD}/mask_multilevel.nii.gz",
        mask=f"{STD}/mask.nii.gz",
        table=f"{STD}/segmentation.tsv",
        summary=f"{STD}/segmentation.json",
    params:
        label=sheet_value("label"),
        crop_mm=sheet_value("crop_mm"),
        seed_mm=sheet_value("seed_mm"),
        resample_mm=config["resample_mm"],
        levels=config["segmentation"]["levels"],
        bone_classes=config["segmentation"]["bone_classes"],
        label_dilation_mm=config["segmentation"]["label_dilation_mm"],
        strict=config["segmentation"]["strict"],
        prior=lambda wc: config["segmentation"]["prior"] if shape_prior_files(wc) else None,
        ingest=lambda wc: config["ingest"] if shape_prior_files(wc) else None,
    log:
        "results/logs/segment/{level}.log",
    benchmark:
        "results/benchmarks/segment/{level}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1  # the shape prior's registration runs on one thread (reproducible: segmentation/prior.py)
    resources:
        mem_mb=3000,
        runtime=15,
    script:
        "../scripts/segment.py"
