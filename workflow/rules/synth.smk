rule synth:
    """Generate the synthetic raw scans of the demo (sheet, meshes, landmarks, truth)."""
    output:
        sheet=f"{STAGE_CONFIGS['synth'].out}/scans.tsv",
    log:
        "logs/synth.log",
    benchmark:
        "benchmarks/synth.tsv"
    conda:
        CONDA_ENV
    params:
        code=code_version("synth"),
        cfg=stage_config("synth"),
    script:
        "../scripts/synth.py"


rule contact_sheet:
    """Front and back renders of the scans in a grid, open and non-manifold edges marked
    (results/qa/contact_sheet.png)."""
    input:
        sheet=config["scans"],
        meshes=[SHEET.loc[s, "mesh"] for s in ALL_SCANS],
    output:
        png=RESULTS.contact_sheet,
    log:
        "logs/qa/contact_sheet.log",
    benchmark:
        "benchmarks/qa/contact_sheet.tsv"
    conda:
        CONDA_ENV
    params:
        code=code_version("contact_sheet"),
    script:
        "../scripts/contact_sheet.py"
