# Ablation study (supplementary): three variants of the full model, each changing one config
# switch (config section `ablations`), trained next to results/model and fitted to the same
# test scans. Preprocessing and samples are shared; only uniform_sampling adds its own
# training samples. `snakemake ablations` builds results/tables/ablation.{csv,md,png}.
# Targets: targets.smk; input functions: inputs.smk and common.smk.


use rule sample as sample_ablation with:
    output:
        RESULTS.variant(SAMPLES, "{variant}"),
    log:
        "logs/ablations/{variant}/sample/{scan}.log",
    benchmark:
        "benchmarks/ablations/{variant}/sample/{scan}.tsv"
    wildcard_constraints:
        variant="uniform_sampling",
    params:
        code=code_version("sample"),
        cfg=lambda wc: ablation_section(wc.variant, "sampling"),


use rule train as train_ablation with:
    input:
        samples=lambda wc: ablation_train_samples(wc.variant),
    output:
        model=ABLATION_MODEL,
        index="results/ablations/{variant}/model/index.json",
        losses="results/ablations/{variant}/model/losses.csv",
        plot="results/ablations/{variant}/model/loss.png",
    log:
        "logs/ablations/{variant}/train.log",
    benchmark:
        "benchmarks/ablations/{variant}/train.tsv"
    wildcard_constraints:
        variant=ablation_regex(),
    params:
        code=code_version("train"),
        scans=train_scan_table(),
        model=stage_config("model"),
        train=lambda wc: ablation_section(wc.variant, "train"),
        resume=lambda wc: f"results/ablations/{wc.variant}/model/resume/last.pt",


use rule fit as fit_ablation with:
    input:
        samples=SAMPLES,
        model=ABLATION_MODEL,
    output:
        latents=RESULTS.variant(FIT_LATENTS, "{variant}"),
        losses="results/ablations/{variant}/fits/{scan}/losses.csv",
    log:
        "logs/ablations/{variant}/fit/{scan}.log",
    benchmark:
        "benchmarks/ablations/{variant}/fit/{scan}.tsv"
    wildcard_constraints:
        scan=test_scan_regex(),
        variant=ablation_regex(),


use rule extract_fit as extract_ablation with:
    input:
        latents=RESULTS.variant(FIT_LATENTS, "{variant}"),
        model=ABLATION_MODEL,
        transform=HEAD_TRANSFORM,
    output:
        mesh=RESULTS.variant(FIT_MESH, "{variant}"),
        scan_mesh=RESULTS.variant(RESULTS.fit_mesh_mm, "{variant}"),
    log:
        "logs/ablations/{variant}/extract/{scan}.log",
    benchmark:
        "benchmarks/ablations/{variant}/extract/{scan}.tsv"
    wildcard_constraints:
        scan=test_scan_regex(),
        variant=ablation_regex(),


use rule metrics as metrics_ablation with:
    input:
        head=HEAD,
        head_texture=HEAD_TEXTURE,
        landmarks=HEAD_LANDMARKS,
        transform=HEAD_TRANSFORM,
        pred=RESULTS.variant(FIT_MESH, "{variant}"),
    output:
        RESULTS.variant(RESULTS.metrics, "{variant}"),
    log:
        "logs/ablations/{variant}/metrics/{scan}/{method}.log",
    benchmark:
        "benchmarks/ablations/{variant}/metrics/{scan}/{method}.tsv"
    wildcard_constraints:
        scan=test_scan_regex(),
        variant=ablation_regex(),
        method="i3dmm",


use rule apps_correspondence as correspondence_ablation with:
    input:
        unpack(lambda wc: ablation_apps_files(wc.variant, "npz")),
    output:
        table="results/ablations/{variant}/correspondence/correspondence.csv",
        png="results/ablations/{variant}/correspondence/errors.png",
        summary="results/ablations/{variant}/correspondence/summary.json",
    log:
        "logs/ablations/{variant}/correspondence.log",
    benchmark:
        "benchmarks/ablations/{variant}/correspondence.tsv"
    wildcard_constraints:
        variant=ablation_regex(),


use rule apps_annotation as annotation_ablation with:
    input:
        unpack(lambda wc: ablation_apps_files(wc.variant, "json")),
    output:
        meshes=[f"results/ablations/{{variant}}/annotation/{s}.ply" for s in TEST_SCANS],
        png="results/ablations/{variant}/annotation/annotation.png",
        table="results/ablations/{variant}/annotation/landmark_transfer.csv",
    log:
        "logs/ablations/{variant}/annotation.log",
    benchmark:
        "benchmarks/ablations/{variant}/annotation.tsv"
    wildcard_constraints:
        variant=ablation_regex(),


rule ablation_table:
    """results/tables/ablation.{csv,md,png}: face-region means per variant, and renders."""
    input:
        metrics=ablation_metric_files(),
        heads=expand(HEAD, scan=TEST_SCANS),
        meshes=ablation_meshes(),
        correspondence=ablation_truth_files(
            "results/apps/correspondence/summary.json",
            "results/ablations/{variant}/correspondence/summary.json",
        ),
        transfer=ablation_truth_files(
            RESULTS.landmark_transfer,
            "results/ablations/{variant}/annotation/landmark_transfer.csv",
        ),
    output:
        csv=report(
            "results/tables/ablation.csv",
            caption="../report/ablation.rst",
            category="Ablation",
        ),
        md="results/tables/ablation.md",
        png=report(
            "results/tables/ablation.png",
            caption="../report/ablation.rst",
            category="Ablation",
        ),
    log:
        "logs/tables/ablation.log",
    benchmark:
        "benchmarks/tables/ablation.tsv"
    conda:
        CONDA_ENV
    params:
        code=code_version("ablation_table"),
        variants=["i3dmm", *ABLATION_VARIANTS],
        scans=TEST_SCANS,
        size=192,
        fscore_mm=fscore_thresholds_mm()[0],
    script:
        "../scripts/ablation_table.py"


rule ablations:
    """Train, fit and tabulate every ablation variant next to the full model."""
    input:
        ablation_targets(),
