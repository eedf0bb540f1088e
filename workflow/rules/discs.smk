# Intervertebral discs of a subject's stacked spine (config spine.discs; off by default).


rule discs:
    """One disc between each two adjacent personalised vertebrae of a subject: the volume
    between the end plates, tetrahedralised, kept clear of both bones; its table and picture."""
    input:
        vertebrae=vertebrae_input(),
        final=subject_points,
    output:
        discs=directory(f"{SUBJ}/discs"),
        table=report(f"{SUBJ}/discs.tsv", caption="../report/discs.rst", category="Intervertebral discs",
                     labels={"subject": "{subject}", "file": "discs.tsv"}),
        png=report(f"{SUBJ}/discs.png", caption="../report/discs.rst", category="Intervertebral discs",
                   labels={"subject": "{subject}", "file": "discs.png"}),
    params:
        levels=subject_levels,
        vertebrae=subject_folder,
        sources=subject_sources,  # {level: control points file, or the points table}
        points=subject_digest,  # a points table's rows of this subject (the table is ancient)
        disc={k: v for k, v in config["spine"]["disc"].items() if k != "material"},
    log:
        "results/logs/discs/{subject}.log",
    benchmark:
        "results/benchmarks/discs/{subject}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=15,
    script:
        "../scripts/discs.py"
