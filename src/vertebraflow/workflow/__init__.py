"""The workflow around the algorithms: config coercion, sample sheets, rule logs, failed.tsv."""
