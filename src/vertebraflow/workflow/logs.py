"""Logging for rule scripts: everything a job says goes to its Snakemake ``log:`` file."""
from __future__ import annotations

import contextlib
import logging
import sys
import time


@contextlib.contextmanager
def rule_logging(log_path, name="vertebraflow"):
    """Send log records, warnings and any traceback of the job to ``log_path``.

    A refused input (a ``ValueError`` subclass with a message naming the file and the
    value) is logged as one clear line; anything else keeps its traceback.
    """
    handler = logging.FileHandler(log_path, mode="w")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    logging.captureWarnings(True)
    log = logging.getLogger(name)
    start = time.perf_counter()
    try:
        yield log
    except ValueError as exc:
        log.error("%s: %s", type(exc).__name__, exc)
        print(f"vertebraflow error: {exc}", file=sys.stderr)
        raise
    except BaseException:
        log.exception("job failed")
        raise
    else:
        log.info("done in %.2f s", time.perf_counter() - start)
    finally:
        root.removeHandler(handler)
        handler.close()
