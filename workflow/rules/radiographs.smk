# Subjects given by a frontal and a lateral radiograph (config key `radiographs`,
# docs/radiographs.md): their control points are reconstructed here, written as
# control_points/{level}.csv, and personalised by rule personalise like any subject's.

rule reconstruct_points:
    """A radiograph subject's points: linear triangulation then weighted least squares on the
    reprojection error, with propagated uncertainty and the views' consistency checks."""
    input:
        files=lambda wc: row_inputs(RADIOGRAPHS[wc.subject]),
        standard=radiograph_standard("landmarks.csv"),
        meshes=radiograph_standard("mc.ply"),  # single-view points
    output:
        table=f"{RAD}/reconstruction.tsv",
        summary=f"{RAD}/reconstruction.json",
    params:
        row=radiograph_row,
        levels=radiograph_levels,
        max_ray_gap_mm=config["radiography"]["max_ray_gap_mm"],
        sigma_px=config["radiography"]["sigma_px"],
    wildcard_constraints:
        subject=RADIOGRAPH_SUBJECT,
    log:
        "results/logs/reconstruct_points/{subject}.log",
    benchmark:
        "results/benchmarks/reconstruct_points/{subject}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    script:
        "../scripts/reconstruct_points.py"


rule radiograph_control_points:
    """One level's reconstructed points as the control-point file personalise reads."""
    localrule: True
    input:
        f"{RAD}/reconstruction.tsv",
    output:
        f"{RAD}/control_points/{{level}}.csv",
    wildcard_constraints:
        subject=RADIOGRAPH_SUBJECT,
    log:
        "results/logs/radiograph_control_points/{subject}_{level}.log",
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=500,
        runtime=2,
    script:
        "../scripts/radiograph_control_points.py"


rule radiograph_overlay:
    """Each radiograph with the personalised vertebrae's projected outlines, the annotated
    and the reprojected points: does the model fit the images?"""
    input:
        table=f"{RAD}/reconstruction.tsv",
        summary=f"{RAD}/reconstruction.json",
        vertebrae=vertebrae_input(),
        images=radiograph_images,
    output:
        subject_report(f"{RAD}/radiographs.png", caption="../report/radiographs.rst", category="Subjects",
               labels={"subject": "{subject}", "figure": "radiographs"}),
    params:
        row=radiograph_row,
        levels=radiograph_levels,
        vertebrae=subject_folder,
    wildcard_constraints:
        subject=RADIOGRAPH_SUBJECT,
    log:
        "results/logs/radiograph_overlay/{subject}.log",
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=1500,
        runtime=5,
    script:
        "../scripts/radiograph_overlay.py"
