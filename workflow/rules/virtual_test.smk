# The virtual compression test of every standard level (docs/fe-virtual-test.md): its
# compression model (the ready-to-run file's, with virtual_test.element tets) solved by CalculiX.


rule virtual_test:
    """Solve one level's compression model: stiffness, apparent modulus, strength (a
    linear-solution yield criterion) and a picture of the minimum principal strain."""
    input:
        material=f"{STD}/material.vtu",
        landmarks=f"{STD}/landmarks.csv",
    output:
        result=f"{STD}/fe/virtual_test.json",
        picture=report(f"{STD}/fe/strain.png", caption="../report/strain.rst", category="Virtual test",
                       labels={"model": "{level}"}),
    params:
        config=config["virtual_test"],
        material=config["material"],
    log:
        "results/logs/virtual_test/{level}.log",
    benchmark:
        "results/benchmarks/virtual_test/{level}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 2
    resources:
        mem_mb=5000,  # ccx's SPOOLES on a level's C3D10 model: 3.5-4.1 GB peak
        runtime=10,
    script:
        "../scripts/virtual_test.py"


rule virtual_test_table:
    """One row per standard level: results/tables/virtual_test.tsv."""
    input:
        expand(f"{STD}/fe/virtual_test.json", level=LEVELS),
    output:
        report("results/tables/virtual_test.tsv", caption="../report/virtual_test.rst", category="Tables"),
    log:
        "results/logs/virtual_test/table.log",
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    script:
        "../scripts/virtual_test_table.py"


rule virtual_test_subject:
    """Optional (virtual_test.subjects): each personalised vertebra of a subject tested as
    a standard level is, one row per level."""
    input:
        vertebrae=vertebrae_input(),
        materials=subject_standard("material.vtu"),
        points=subject_points,
    output:
        report(f"{SUBJ}/virtual_test.tsv", caption="../report/virtual_test.rst", category="Virtual test",
               labels={"model": "{subject}"}),
    params:
        levels=subject_levels,
        vertebrae=subject_folder,
        sources=subject_sources,  # {level: control points file, or the points table}
        points=subject_digest,
        material=config["material"],
        config=config["virtual_test"],
    log:
        "results/logs/virtual_test_subject/{subject}.log",
    benchmark:
        "results/benchmarks/virtual_test_subject/{subject}.tsv"
    conda:
        "../envs/vertebraflow.yaml"
    threads: 2
    resources:
        mem_mb=5000,  # ccx's SPOOLES on a level's C3D10 model: 3.5-4.1 GB peak
        runtime=30,
    script:
        "../scripts/virtual_test_subject.py"
