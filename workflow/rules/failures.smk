# Failed scans: which scans this run leaves out (a current failure record, or missing files),
# and the scan lists every other rule file uses (ALL_SCANS, TRAIN_SCANS, TEST_SCANS,
# ALIGN_SCANS). Included right after common.smk: the rules are built from these lists.


# A per-scan step that fails on a scan writes its failure record (i3dmm.preprocess.failures).
FAILURE_RECORD = RESULTS.failure
# The steps that write failure records: (script, its `cfg` param).
FAILING_STEPS = {
    "lift_landmarks": stage_config("landmarks"),
    "crop": stage_config("preprocess").get("crop") or {},
    "register": stage_config("preprocess").get("align") or {},
    "close": stage_config("preprocess").get("close") or {},
}


def failed_scans():
    """Scans left out of this run, {scan: {"step", "error"}}: those with a current failure
    record, and those whose files are missing. A stale record (the scan's files or
    the step's settings changed) lets the scan back in: its empty placeholder outputs are
    removed so that its steps run again."""
    from i3dmm.preprocess.failures import current_failure

    settings = None
    out = {}
    for scan in SHEET_SCANS:
        row = SHEET.loc[scan]
        if row["missing"]:
            out[scan] = {"step": "inputs", "error": row["missing"]}
        path = FAILURE_RECORD.format(scan=scan)
        if scan in out or not os.path.exists(path):
            continue
        if settings is None:
            settings = {
                s: {"cfg": c, "code": code_version(s)} for s, c in FAILING_STEPS.items()
            }
        record = current_failure(path, [row["mesh"], row["landmarks"]], settings)
        if record is not None:
            out[scan] = {"step": record["step"], "error": record["error"]}
        else:
            for placeholder in (
                LIFTED,
                CROPPED,
                CROPPED_TEXTURE,
                ALIGN_RECORD,
            ):
                placeholder = placeholder.format(scan=scan)
                if os.path.exists(placeholder) and os.path.getsize(placeholder) == 0:
                    os.remove(placeholder)
    return out


def exclude_failed_training_scans():
    return STAGE_CONFIGS["preprocess"].failed_training_scans == "exclude"


def left_out_scans():
    """FAILED: failed_scans(), without the training scans when the config says `stop`
    (a failed training scan then stays in, and its failure stops alignment and training).
    """
    failed = failed_scans()
    if exclude_failed_training_scans():
        return failed
    return {s: f for s, f in failed.items() if SHEET.loc[s, "split"] != "train"}


FAILED = left_out_scans()
# The alignment keeps a failed training scan among its inputs (the failed steps leave empty
# placeholders it skips), so that its jobs stay the same from one run to the next.
ALIGN_SCANS = [
    s
    for s in SHEET_SCANS
    if SHEET.loc[s, "split"] == "train" and FAILED.get(s, {}).get("step") != "inputs"
]
ALL_SCANS = [s for s in SHEET_SCANS if s not in FAILED]
TRAIN_SCANS = [s for s in ALL_SCANS if SHEET.loc[s, "split"] == "train"]
TEST_SCANS = [s for s in ALL_SCANS if SHEET.loc[s, "split"] == "test"]


def failure_record(wildcards):
    """Params of the steps that record failures: the scan's failure record, its raw files,
    and whether a failure finishes with placeholders (a training scan, failures excluded).
    """
    return FAILURE_RECORD.format(scan=wildcards.scan)


def raw_files(wildcards):
    return [SHEET.loc[wildcards.scan, "mesh"], SHEET.loc[wildcards.scan, "landmarks"]]


def exclude_on_failure(wildcards):
    train = SHEET.loc[wildcards.scan, "split"] == "train"
    return bool(train and exclude_failed_training_scans())
