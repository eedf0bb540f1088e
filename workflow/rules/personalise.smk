SUBJ = "results/subjects/{subject}"


rule landmarks:
    """Six initial control points on the standard model (detected, or the sheet's file)."""
    input:
        mask=f"{STD}/mask.nii.gz",
        mesh=f"{STD}/mc.ply",
        override=landmark_override,
    output:
        csv=f"{STD}/landmarks.csv",
        mrk=f"{STD}/landmarks.mrk.json",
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
    """Dual kriging of a standard vertebra (surface, decimated, tets) onto a subject's points."""
    input:
        initial=f"{STD}/landmarks.csv",
        final=control_points,
        surface=f"{STD}/mc.ply",
        decimated=f"{STD}/decimated.ply",
        tets=f"{STD}/cdt.vtu",
    output:
        surface=f"{SUBJ}/{{level}}.ply",
        decimated=f"{SUBJ}/{{level}}_decimated.ply",
        tets=f"{SUBJ}/{{level}}.vtu",
        stats=f"{SUBJ}/{{level}}_deformation.json",
    params:
        drift=config["kriging"]["drift"],
        kernel=config["kriging"]["kernel"],
        nugget=config["kriging"]["nugget"],
    log:
        "results/logs/personalise/{subject}_{level}.log",
    benchmark:
        "results/benchmarks/personalise/{subject}_{level}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    script:
        "../scripts/personalise.py"


rule stack:
    """A subject's personalised vertebrae as one spine, its picture and its indices."""
    input:
        decimated=lambda wc: expand(f"{SUBJ}/{{level}}_decimated.ply", subject=wc.subject, level=subject_levels(wc)),
        surfaces=lambda wc: expand(f"{SUBJ}/{{level}}.ply", subject=wc.subject, level=subject_levels(wc)),
        control_points=lambda wc: [SUBJECTS[wc.subject][lv] for lv in subject_levels(wc)],
    output:
        vtm=f"{SUBJ}/spine.vtm",
        ply=f"{SUBJ}/spine.ply",
        png=report(f"{SUBJ}/spine.png", caption="../report/spine.rst", category="Subjects",
                   labels={"subject": "{subject}"}),
        indices=f"{SUBJ}/indices.json",
    params:
        levels=subject_levels,
    log:
        "results/logs/stack/{subject}.log",
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    script:
        "../scripts/stack.py"


rule deformation_table:
    """One row per personalised vertebra: residuals, displacements, inverted tets, self-intersections."""
    input:
        [f"results/subjects/{s}/{lv}_deformation.json" for s in sorted(SUBJECTS) for lv in sorted(SUBJECTS[s])],
    output:
        report("results/tables/deformation.tsv", caption="../report/deformation.rst", category="Tables"),
    log:
        "results/logs/tables/deformation.log",
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    script:
        "../scripts/deformation_table.py"
