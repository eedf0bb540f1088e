rule tables:
    """The paper's Table 1 (marching cubes vs CDT) and the segmentation table, one row per model."""
    input:
        geometry=expand(f"{STD}/geometry.json", level=LEVELS),
        segmentation=expand(f"{STD}/segmentation.json", level=LEVELS),
        mc=expand(f"{STD}/mc.json", level=LEVELS),
        cdt=expand(f"{STD}/cdt.json", level=LEVELS),
        decimated=expand(f"{STD}/decimated.json", level=LEVELS),
        comparison=expand(f"{STD}/mc_vs_cdt.json", level=LEVELS),
    output:
        mesh_comparison=report("results/tables/mesh_comparison.tsv", caption="../report/mesh_comparison.rst",
                               category="Tables"),
        segmentation=report("results/tables/segmentation.tsv", caption="../report/segmentation.rst",
                            category="Tables"),
    params:
        levels=LEVELS,
    log:
        "results/logs/tables/tables.log",
    conda:
        "../envs/vertebraflow.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    script:
        "../scripts/tables.py"
