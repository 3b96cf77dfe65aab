# Preprocessing chain: lift landmarks -> crop -> align (train) / register (test)
# -> close + normalise -> QA. After adding TRAIN scans, run `snakemake align_all` first and
# then `snakemake`: the align rule rewrites every scan's record with its previous content when
# the transform moved less than the tolerance, and Snakemake's checksums of these small files
# then keep `close` from re-running for those scans (within one invocation Snakemake schedules
# every consumer of a re-run job).


rule missing_input:
    """Fails with the scan sheet's message: a file the sheet lists for this scan does not
    exist. It stands in for the scan's raw files, so only this scan's jobs wait on it.
    """
    output:
        MISSING_INPUT,
    log:
        "logs/missing/{scan}.log",
    benchmark:
        "benchmarks/missing/{scan}.tsv"
    conda:
        CONDA_ENV
    params:
        code=code_version("missing_input"),
        message=lambda wc: SHEET.loc[wc.scan, "missing"],
    script:
        "../scripts/missing_input.py"


rule lift_landmarks:
    """Lift the 8 face landmarks to the mesh (ray casting; dlib detection if needed)."""
    input:
        unpack(raw_inputs),
    output:
        LIFTED,
    log:
        "logs/landmarks/{scan}.log",
    benchmark:
        "benchmarks/landmarks/{scan}.tsv"
    conda:
        CONDA_ENV
    params:
        code=code_version("lift_landmarks"),
        cfg=stage_config("landmarks"),
        failure=failure_record,
        raw=raw_files,
        exclude=exclude_on_failure,
    script:
        "../scripts/lift_landmarks.py"


rule crop:
    """Cut the head and neck off the bust (landmark plane + neck cut); vertex colours from the
    texture, and the texture's per-corner coordinates beside the mesh."""
    input:
        mesh=lambda wc: raw_inputs(wc)["mesh"],
        landmarks=LIFTED,
    output:
        CROPPED,
        texture=CROPPED_TEXTURE,
    log:
        "logs/crop/{scan}.log",
    benchmark:
        "benchmarks/crop/{scan}.tsv"
    conda:
        CONDA_ENV
    params:
        code=code_version("crop"),
        cfg=preprocess_cfg("crop"),
        failure=failure_record,
        raw=raw_files,
        exclude=exclude_on_failure,
    script:
        "../scripts/crop.py"


rule align:
    """Pairwise Procrustes + synchronisation of the training scans, refined by ICP on the face."""
    input:
        landmarks=expand(LIFTED, scan=ALIGN_SCANS),
        cropped=expand(CROPPED, scan=ALIGN_SCANS),
    output:
        records=[update(ALIGN_RECORD.format(scan=s)) for s in ALIGN_SCANS],
        summary=ALIGN_SUMMARY,
        patches=RESULTS.align_patches,
    log:
        "logs/align/align.log",
    benchmark:
        "benchmarks/align.tsv"
    conda:
        CONDA_ENV
    params:
        code=code_version("align"),
        scans=ALIGN_SCANS,
        cfg=preprocess_cfg("align"),
    script:
        "../scripts/align.py"


rule register:
    """Align one test scan onto the training scans (mean landmarks, then ICP on the face)."""
    input:
        landmarks=LIFTED,
        cropped=CROPPED,
        summary=ALIGN_SUMMARY,
        patches=RESULTS.align_patches,
    output:
        update(ALIGN_RECORD),
    log:
        "logs/align/{scan}.log",
    benchmark:
        "benchmarks/align/{scan}.tsv"
    wildcard_constraints:
        scan=test_scan_regex(),
    conda:
        CONDA_ENV
    params:
        code=code_version("register"),
        cfg=preprocess_cfg("align"),
        failure=failure_record,
        raw=raw_files,
        exclude=exclude_on_failure,
    script:
        "../scripts/register.py"


rule align_all:
    """Target: every scan's alignment record (run this first after adding training scans)."""
    input:
        expand(ALIGN_RECORD, scan=ALL_SCANS),


rule close:
    """Repair, close the neck and other holes, normalise into the unit cube; the texture file
    follows the head."""
    input:
        cropped=CROPPED,
        cropped_texture=CROPPED_TEXTURE,
        landmarks=LIFTED,
        align=align_record,
    output:
        head=HEAD,
        transform=HEAD_TRANSFORM,
        landmarks=HEAD_LANDMARKS,
        texture=HEAD_TEXTURE,
    log:
        "logs/close/{scan}.log",
    benchmark:
        "benchmarks/close/{scan}.tsv"
    conda:
        CONDA_ENV
    params:
        code=code_version("close"),
        cfg=preprocess_cfg("close"),
        failure=failure_record,
        raw=raw_files,
        exclude=exclude_on_failure,
        test=lambda wc: SHEET.loc[wc.scan, "split"] == "test",
    script:
        "../scripts/close.py"


rule qa_render:
    """Front + side render of one preprocessed head with its landmarks."""
    input:
        head=HEAD,
        landmarks=HEAD_LANDMARKS,
    output:
        RESULTS.qa_render,
    log:
        "logs/qa/preprocess/{scan}.log",
    benchmark:
        "benchmarks/qa/preprocess/{scan}.tsv"
    conda:
        CONDA_ENV
    params:
        code=code_version("qa_render"),
        size=STAGE_CONFIGS["preprocess"].qa.size,
    script:
        "../scripts/qa_render.py"


rule qa_preprocess:
    """QA grid over all scans and the table results/qa/preprocess.tsv."""
    input:
        heads=expand(HEAD, scan=ALL_SCANS),
        landmarks=expand(HEAD_LANDMARKS, scan=ALL_SCANS),
        transforms=expand(HEAD_TRANSFORM, scan=ALL_SCANS),
        renders=expand(RESULTS.qa_render, scan=ALL_SCANS),
        summary=ALIGN_SUMMARY,
    output:
        grid=RESULTS.qa_grid,
        table=RESULTS.qa_table,
    log:
        "logs/qa/preprocess.log",
    benchmark:
        "benchmarks/qa/preprocess.tsv"
    conda:
        CONDA_ENV
    params:
        code=code_version("qa_preprocess"),
        scans=ALL_SCANS,
        splits=[SHEET.loc[s, "split"] for s in ALL_SCANS],
        cols=STAGE_CONFIGS["preprocess"].qa.cols,
        max_residual_mm=STAGE_CONFIGS["preprocess"].qa.max_residual_mm,
    script:
        "../scripts/qa_preprocess.py"
