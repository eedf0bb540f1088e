"""One function per workflow stage: read the stage's inputs, call the algorithm modules,
write the outputs atomically. The Snakemake rule scripts only call these, so every stage
runs (and is tested) without Snakemake too.

One module per rule group (``workflow/rules/*.smk``), imported by its rule scripts alone
(this package imports none of them, so a job pays only its own stage's imports):
``ingest``, ``segment``, ``standard`` (mesh), ``personalise``, ``cohort`` (the batches, with
``batch_files`` and ``subject_files``), ``discs``, ``export``, ``virtual_test``, ``accuracy``, ``tables``.
"""
