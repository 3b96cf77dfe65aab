# Fitting test scans: latent optimisation with the network frozen, then mesh
# extraction (coarse-to-fine marching cubes) in the model frame and in the scan's frame (mm).
# Baseline (a), the mean shape, is the model at the mean training codes (one mesh).
# Targets: targets.smk; input functions: inputs.smk and common.smk.


rule fit:
    """Optimise z_geo, z_col of one test scan (Adam; fit.prior, fit.landmark: optional terms)."""
    input:
        samples=SAMPLES,
        model=MODEL,
    output:
        latents=FIT_LATENTS,
        losses="results/fits/{scan}/losses.csv",
    log:
        "logs/fit/{scan}.log",
    benchmark:
        "benchmarks/fit/{scan}.tsv"
    wildcard_constraints:
        scan=test_scan_regex(),
    conda:
        CONDA_ENV
    threads: 2
    resources:
        gpu=1,
    params:
        code=code_version("fit"),
        cfg=stage_config("fit"),
    script:
        "../scripts/fit.py"


rule extract_fit:
    """Marching cubes of a fit with ColorNet vertex colours; model frame and scan frame (mm)."""
    input:
        latents=FIT_LATENTS,
        model=MODEL,
        transform=HEAD_TRANSFORM,
    output:
        mesh=FIT_MESH,
        scan_mesh=RESULTS.fit_mesh_mm,
    log:
        "logs/extract/{scan}.log",
    benchmark:
        "benchmarks/extract/{scan}.tsv"
    wildcard_constraints:
        scan=test_scan_regex(),
    conda:
        CONDA_ENV
    threads: 2
    resources:
        gpu=1,
    params:
        code=code_version("extract"),
        cfg=stage_config("extract"),
    script:
        "../scripts/extract.py"


rule extract_mean:
    """Baseline (a): the mesh of the mean training codes (no fitting), model frame."""
    input:
        model=MODEL,
    output:
        mesh=RESULTS.mean_mesh,
    log:
        "logs/extract/mean.log",
    benchmark:
        "benchmarks/extract/mean.tsv"
    conda:
        CONDA_ENV
    threads: 2
    resources:
        gpu=1,
    params:
        code=code_version("extract"),
        cfg=stage_config("extract"),
    script:
        "../scripts/extract.py"
