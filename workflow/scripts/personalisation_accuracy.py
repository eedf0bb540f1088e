from vertebraflow.workflow.logs import rule_logging
from vertebraflow.stages.accuracy import personalisation_accuracy

p = snakemake.params
with rule_logging(snakemake.log[0]):
    personalisation_accuracy(
        p.levels, p.scans, snakemake.input.meshes, snakemake.input.landmarks,
        snakemake.output.table, snakemake.output.png,
        all_pairs=p.all_pairs, trials=p.trials, noise_mm=p.noise_mm, samples=p.samples, seed=p.seed,
        drift=p.drift, kernel=p.kernel, nugget=p.nugget, prealign=p.prealign, threads=snakemake.threads,
    )
