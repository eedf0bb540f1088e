rule landmarks:
    """Initial control points on the standard model: the six stereo-radiographic points and
    the extended set (detected, or the sheet's file)."""
    input:
        mask=f"{STD}/mask.nii.gz",
        mesh=f"{STD}/mc.ply",
        override=landmark_override,
    output:
        csv=f"{STD}/landmarks.csv",
        mrk=f"{STD}/landmarks.mrk.json",
    params:
        # the points' definition: a change reruns files written by an earlier detector
        # (before v2 they were the end plate's anterior/posterior rims and pedicle walls)
        definition="v2: end plate centres, pedicle extremities, extended set",
    log:
        "results/logs/landmarks/{level}.log",
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    script:
        "../scripts/landmarks.py"


rule personalise:
    """One subject: dual kriging of each of its standard vertebrae (surface, decimated,
    tets) onto its control points, then the stacked spine, its picture and indices.
    One job per subject keeps start-up and imports out of the per-vertebra cost."""
    input:
        initial=subject_standard("landmarks.csv"),
        surface=subject_standard("mc.ply"),
        decimated=subject_standard("decimated.ply"),
        tets=subject_standard("cdt.vtu"),
        final=subject_points,
    output:
        vertebrae=directory(f"{SUBJ}/vertebrae"),
        deformation=f"{SUBJ}/deformation.tsv",
        vtm=f"{SUBJ}/spine.vtm",
        vtm_pieces=directory(f"{SUBJ}/spine"),  # the .vtm's pieces: declared, so a failed job leaves none
        ply=f"{SUBJ}/spine.ply",
        png=subject_report(f"{SUBJ}/spine.png", caption="../report/spine.rst", category="Subjects",
                   labels={"subject": "{subject}"}),
        indices=f"{SUBJ}/indices.json",
    params:
        levels=subject_levels,
        sources=subject_sources,
        points=subject_digest,  # a points table's rows of this subject (the table is ancient)
        drift=config["kriging"]["drift"],
        kernel=config["kriging"]["kernel"],
        nugget=config["kriging"]["nugget"],
        prealign=config["kriging"]["prealign"],
    log:
        "results/logs/personalise/{subject}.log",
    benchmark:
        "results/benchmarks/personalise/{subject}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=15,
    script:
        "../scripts/personalise.py"


rule personalise_batch:
    """A batch of cohort.batch_size subjects in one job: each subject's deformation rows and
    indices (the functions of `personalise`, so the same numbers) and, in large cohorts, the
    subject's chosen files from the same in-memory result (those of its own jobs, byte for byte).
    A subject that fails is a `failed` row of the status table with its reason; the job
    goes on with the others and succeeds."""
    input:
        initial=batch_standard("landmarks.csv"),
        surface=batch_standard("mc.ply"),
        decimated=batch_standard("decimated.ply"),
        tets=batch_standard("cdt.vtu"),
        final=batch_points,
        materials=batch_materials,  # the FE files' standard materials, when the batch writes them
    output:
        status=f"{BATCH}/status.tsv",
        deformation=f"{BATCH}/deformation.tsv",
        indices=f"{BATCH}/indices.tsv",
        # above cohort.subject_jobs_up_to subjects: the subjects' heavy files, listed here (docs/cohorts.md)
        **({"files": f"{BATCH}/files.tsv"} if BATCH_FILES else {}),
    params:
        levels=batch_levels,
        subjects=batch_subjects,  # membership: a subject added to the batch reruns it
        points=batch_digest,  # a points table's rows of these subjects (the table is ancient)
        drift=config["kriging"]["drift"],
        kernel=config["kriging"]["kernel"],
        nugget=config["kriging"]["nugget"],
        prealign=config["kriging"]["prealign"],
        **batch_files_params(),  # which files, FE formats and material
    log:
        "results/logs/personalise_batch/{batch}.log",
    benchmark:
        "results/benchmarks/personalise_batch/{batch}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=cohort.batch_mem_mb(bool(BATCH_FILES)),
        runtime=batch_runtime,  # minutes (vertebraflow.workflow.cohort.batch_runtime_minutes)
    script:
        "../scripts/personalise_batch.py"


rule cohort_tables:
    """The cohort's tables from its batches: results/tables/deformation.tsv (one row per
    personalised vertebra: residuals, displacements, inverted tets, self-intersections,
    principal stretches, volume ratio, interpenetration, plausibility warnings),
    indices.tsv (one row per subject) and subjects.tsv (each subject ok or failed, why)."""
    input:
        status=expand(f"{BATCH}/status.tsv", batch=sorted(BATCHES)),
        deformation=expand(f"{BATCH}/deformation.tsv", batch=sorted(BATCHES)),
        indices=expand(f"{BATCH}/indices.tsv", batch=sorted(BATCHES)),
    output:
        deformation=report("results/tables/deformation.tsv", caption="../report/deformation.rst", category="Tables"),
        indices=report("results/tables/indices.tsv", caption="../report/indices.rst", category="Tables"),
        status="results/tables/subjects.tsv",
    log:
        "results/logs/tables/cohort.log",
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=5,
    script:
        "../scripts/cohort_tables.py"


rule cohort_report:
    """The report's cohort page: one figure of the distributions over the subjects (Cobb
    angle, lordosis, axial rotation per level, warnings) and the table of the subjects
    that failed or were flagged; no picture per subject, so it reads the same at 10,000."""
    input:
        indices="results/tables/indices.tsv",
        deformation="results/tables/deformation.tsv",
        status="results/tables/subjects.tsv",
    output:
        png=report("results/tables/cohort.png", caption="../report/cohort.rst", category="Cohort"),
        flagged=report("results/tables/flagged.tsv", caption="../report/flagged.rst", category="Cohort"),
    log:
        "results/logs/tables/cohort_report.log",
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=5,
    script:
        "../scripts/cohort_report.py"
