# Finite-element export with bone material from the CT, and the interactive viewers.


rule fe_standard:
    """Standard tets + HU volume -> per-element bone material (Bonemat-style) and the
    level's FE model in Abaqus, Gmsh and FEBio formats, with its end-plate regions and
    axes, and its ready-to-run compression model (docs/fe-virtual-test.md)."""
    input:
        tets=f"{STD}/cdt.vtu",
        volume=f"{STD}/volume.nii.gz",
        landmarks=f"{STD}/landmarks.csv",
    output:
        material=f"{STD}/material.vtu",
        **{ext: f"{STD}/fe/{{level}}.{ext}" for ext in FE_FORMATS},  # fe.formats
        axes=f"{STD}/fe/{{level}}_axes.json",
        # the compression model for CalculiX (the virtual test's input), and FEBio's twin with fe.formats' feb
        compression_inp=f"{STD}/fe/{{level}}_compression.inp",
        **({"compression_feb": f"{STD}/fe/{{level}}_compression.feb"} if "feb" in FE_FORMATS else {}),
        materials=report(f"{STD}/fe/materials.tsv", caption="../report/fe_materials.rst",
                         category="Finite-element models", labels={"model": "{level}"}),
    params:
        material=config["material"],
        displacement_mm=config["virtual_test"]["displacement_mm"],
    log:
        "results/logs/fe_standard/{level}.log",
    benchmark:
        "results/benchmarks/fe_standard/{level}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    script:
        "../scripts/fe_standard.py"


rule fe_subject:
    """A subject's personalised vertebrae as one FE model, one element set per vertebra,
    each element with its standard model's material."""
    input:
        vertebrae=vertebrae_input("fe"),
        materials=subject_standard("material.vtu"),
        discs=subject_discs,  # spine.discs (workflow/rules/discs.smk)
        points=subject_points,  # end-plate regions
    output:
        **{ext: f"{SUBJ}/fe/{{subject}}.{ext}" for ext in FE_FORMATS},  # fe.formats
        axes=f"{SUBJ}/fe/{{subject}}_axes.json",
        materials=subject_report(f"{SUBJ}/fe/materials.tsv", caption="../report/fe_materials.rst",
                         category="Finite-element models", labels={"model": "{subject}"}),
    params:
        levels=subject_levels,
        vertebrae=subject_folder,
        sources=subject_sources,  # {level: control points file, or the points table}
        points=subject_digest,  # a points table's rows of this subject (the table is ancient)
        material=config["material"],
        disc_material=config["spine"]["disc"]["material"],
    log:
        "results/logs/fe_subject/{subject}.log",
    benchmark:
        "results/benchmarks/fe_subject/{subject}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=10,
    script:
        "../scripts/fe_subject.py"


rule viewer_standard:
    """Self-contained interactive 3D page of one standard model (three.js inlined)."""
    input:
        mc=f"{STD}/mc.ply",
        cdt=f"{STD}/cdt_surface.ply",
        decimated=f"{STD}/decimated.ply",
        landmarks=f"{STD}/landmarks.csv",
    output:
        report(f"{STD}/viewer.html", caption="../report/viewer.rst", category="3D viewers",
               labels={"model": "{level}"}),
    log:
        "results/logs/viewer_standard/{level}.log",
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    script:
        "../scripts/viewer_standard.py"


rule viewer_subject:
    """Self-contained interactive 3D page of a subject's personalised spine."""
    input:
        vertebrae=vertebrae_input("viewer"),
        final=subject_points,
        discs=subject_discs,
    output:
        subject_report(f"{SUBJ}/viewer.html", caption="../report/viewer.rst", category="3D viewers",
               labels={"model": "{subject}"}),
    params:
        levels=subject_levels,
        vertebrae=subject_folder,
        sources=subject_sources,
        points=subject_digest,
    log:
        "results/logs/viewer_subject/{subject}.log",
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    script:
        "../scripts/viewer_subject.py"
