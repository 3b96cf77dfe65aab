# After every run (also one that failed, e.g. with --keep-going): which scans finished their
# preprocessing, which failed at which step and why (RESULTS.preprocess_status, and the failed
# ones in Snakemake's log), which no job could write, since none can depend on a failed one.


PREPROCESS_STATUS = RESULTS.preprocess_status


def preprocess_steps(scan):
    """A scan's preprocessing steps in order: (rule name, output, log), the scan filled in."""
    align = rules.align if SHEET.loc[scan, "split"] == "train" else rules.register
    steps = [
        (rules.lift_landmarks, LIFTED),
        (rules.crop, CROPPED),
        # the per-scan record (the pattern of register's output; align writes them too)
        (align, rules.register.output[0]),
        (rules.close, HEAD),
        (rules.qa_render, rules.qa_render.output[0]),
    ]
    return [
        (r.rule.name, str(out).format(scan=scan), str(r.log[0]).format(scan=scan))
        for r, out in steps
    ]


def preprocess_status():
    """Write PREPROCESS_STATUS (each scan ok, failed at a step with its error, or not run)
    and log the failed scans: run by the onsuccess/onerror handlers after a run."""
    from snakemake.logging import logger

    from i3dmm.preprocess.qa import run_qa_status

    if not SHEET_SCANS:
        return
    failed = failed_scans()  # this run's failures recorded too
    table = run_qa_status(
        SHEET_SCANS,
        [SHEET.loc[s, "split"] for s in SHEET_SCANS],
        [SHEET.loc[s, "missing"] for s in SHEET_SCANS],
        [preprocess_steps(s) for s in SHEET_SCANS],
        PREPROCESS_STATUS,
        [failed.get(s) for s in SHEET_SCANS],
    )
    failed = table[table["status"] == "failed"]
    done = int((table["status"] == "ok").sum())
    logger.info(
        f"preprocessing: {done} of {len(table)} scans done ({PREPROCESS_STATUS})"
    )
    for row in failed.itertuples():
        logger.error(
            f"preprocessing of scan {row.scan!r} failed in {row.step}: {row.error}"
        )
