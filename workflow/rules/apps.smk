# Applications: texture transfer, correspondence evaluation, one-shot annotation
# transfer, semantic editing, random sampling and face completion. Figures ray cast the
# extracted meshes (apps.renderer: raycast) or sphere trace the networks (spheretrace).
# Targets: targets.smk; input functions: inputs.smk and common.smk.


rule apps:
    """Build every application output (`snakemake apps`)."""
    input:
        apps_targets(),


rule apps_texture_transfer:
    """Scan B's geometry with scan A's colours: latent swap (figure) and correspondences (mesh)."""
    input:
        model=MODEL,
        latents_a=FIT_LATENTS.format(scan="{src}"),
        latents_b=FIT_LATENTS.format(scan="{dst}"),
        mesh_a=FIT_MESH.format(scan="{src}"),
        mesh_b=FIT_MESH.format(scan="{dst}"),
    output:
        png=report(
            "results/apps/texture_transfer/{src}/to_{dst}.png",
            caption="../report/apps_texture_transfer.rst",
            category="Applications",
            subcategory="Texture transfer",
        ),
        mesh="results/apps/texture_transfer/{src}/to_{dst}.ply",
    log:
        "logs/apps/texture_transfer/{src}_to_{dst}.log",
    benchmark:
        "benchmarks/apps/texture_transfer/{src}_to_{dst}.tsv"
    wildcard_constraints:
        src=test_scan_regex(),
        dst=test_scan_regex(),
    conda:
        CONDA_ENV
    threads: 1
    resources:
        gpu=1,
    params:
        code=code_version("apps_texture_transfer"),
        cfg=apps_params(*APPS_VIEW),
    script:
        "../scripts/apps_texture_transfer.py"


rule apps_correspondence:
    """Correspondence errors (mm) between the test fits with the generator's template truth."""
    input:
        **apps_scan_files(apps_truth_scans()),
        model=MODEL,
        truth=apps_truth_files("npz"),
    output:
        table=report(
            RESULTS.correspondence,
            caption="../report/apps_correspondence.rst",
            category="Applications",
            subcategory="Correspondences",
        ),
        png=report(
            "results/apps/correspondence/errors.png",
            caption="../report/apps_correspondence.rst",
            category="Applications",
            subcategory="Correspondences",
        ),
        summary="results/apps/correspondence/summary.json",
    log:
        "logs/apps/correspondence.log",
    benchmark:
        "benchmarks/apps/correspondence.tsv"
    conda:
        CONDA_ENV
    threads: 1
    resources:
        gpu=1,
    params:
        code=code_version("apps_correspondence"),
        scans=apps_truth_scans(),
        cfg=apps_params(
            "region", "max_template_gap_mm", "max_extra_hair", "max_points", "seed"
        ),
    script:
        "../scripts/apps_correspondence.py"


rule apps_annotation:
    """One-shot annotation transfer: segmentation and landmarks of one fit to every test scan."""
    input:
        **apps_scan_files(TEST_SCANS),
        model=MODEL,
        truth=apps_truth_files("json"),
    output:
        meshes=[f"results/apps/annotation/{s}.ply" for s in TEST_SCANS],
        png=report(
            "results/apps/annotation/annotation.png",
            caption="../report/apps_annotation.rst",
            category="Applications",
            subcategory="Annotation transfer",
        ),
        table=report(
            RESULTS.landmark_transfer,
            caption="../report/apps_annotation.rst",
            category="Applications",
            subcategory="Annotation transfer",
        ),
    log:
        "logs/apps/annotation.log",
    benchmark:
        "benchmarks/apps/annotation.tsv"
    conda:
        CONDA_ENV
    threads: 1
    resources:
        gpu=1,
    params:
        code=code_version("apps_annotation"),
        scans=TEST_SCANS,
        truth_scans=apps_truth_scans() if apps_has_truth() else [],
        source=apps_scan("annotation_source"),
        cfg=apps_params("image_size", "annotation_tie_mm"),
    script:
        "../scripts/apps_annotation.py"


rule apps_components:
    """Principal components figure: identity PCs, expressions and hairstyles of one fit."""
    input:
        model=MODEL,
        # Input functions: the scan is known only once the sheet lists test scans (the
        # synth invocation parses this rule before any exist).
        latents=lambda wc: FIT_LATENTS.format(scan=apps_scan("edit_scan")),
        mesh=lambda wc: FIT_MESH.format(scan=apps_scan("edit_scan")),
    output:
        png=report(
            "results/apps/edit/components.png",
            caption="../report/apps_components.rst",
            category="Applications",
            subcategory="Semantic editing",
        ),
    log:
        "logs/apps/components.log",
    benchmark:
        "benchmarks/apps/components.tsv"
    conda:
        CONDA_ENV
    threads: 1
    resources:
        gpu=1,
    params:
        code=code_version("apps_components"),
        cfg=apps_params("grid_components", "grid_sigmas", *APPS_VIEW),
    script:
        "../scripts/apps_components.py"


rule apps_edit:
    """The configured edits of one fitted scan: a mesh per edit and a figure."""
    input:
        model=MODEL,
        latents=FIT_LATENTS,
        mesh=FIT_MESH,
    output:
        meshes=[f"results/apps/edit/{{scan}}/{e}.ply" for e in apps_edit_labels()],
        png=report(
            "results/apps/edit/{scan}/edits.png",
            caption="../report/apps_edit.rst",
            category="Applications",
            subcategory="Semantic editing",
        ),
    log:
        "logs/apps/edit/{scan}.log",
    benchmark:
        "benchmarks/apps/edit/{scan}.tsv"
    wildcard_constraints:
        scan=test_scan_regex(),
    conda:
        CONDA_ENV
    threads: 1
    resources:
        gpu=1,
    params:
        code=code_version("apps_edit"),
        cfg=apps_params("edits", *APPS_VIEW),
        extract=stage_config("extract"),
    script:
        "../scripts/apps_edit.py"


rule apps_sample:
    """Random heads from the latent PCA (supplementary recipe): meshes, codes and a figure."""
    input:
        model=MODEL,
    output:
        meshes=[
            f"results/apps/samples/sample_{k}.ply"
            for k in range(apps_config().n_samples)
        ],
        codes="results/apps/samples/codes.npz",
        png=report(
            "results/apps/samples/samples.png",
            caption="../report/apps_samples.rst",
            category="Applications",
            subcategory="Random sampling",
        ),
    log:
        "logs/apps/samples.log",
    benchmark:
        "benchmarks/apps/samples.tsv"
    conda:
        CONDA_ENV
    threads: 1
    resources:
        gpu=1,
    params:
        code=code_version("apps_sample"),
        cfg=apps_params(
            "n_samples",
            "seed",
            "sample_geo_id_std",
            "sample_col_id_std",
            "sample_expression_std",
            *APPS_VIEW,
        ),
        extract=stage_config("extract"),
    script:
        "../scripts/apps_sample.py"


rule apps_completion:
    """Complete the face of a test scan with one hairstyle (fit with a hairstyle regulariser)."""
    input:
        model=MODEL,
        samples=SAMPLES,
    output:
        mesh="results/apps/completion/{scan}/{hairstyle}.ply",
        latents="results/apps/completion/{scan}/{hairstyle}.pt",
    log:
        "logs/apps/completion/{scan}_{hairstyle}.log",
    benchmark:
        "benchmarks/apps/completion/{scan}_{hairstyle}.tsv"
    wildcard_constraints:
        scan=test_scan_regex(),
        hairstyle="|".join(apps_config().completion_hairstyles),
    conda:
        CONDA_ENV
    threads: 1
    resources:
        gpu=1,
    params:
        code=code_version("apps_completion"),
        cfg=apps_params("completion_radius", "completion_weight"),
        fit=stage_config("fit"),
        extract=stage_config("extract"),
    script:
        "../scripts/apps_completion.py"


rule apps_completion_figure:
    """Figure of a face completion: the face-only input and each hairstyle's head."""
    input:
        model=MODEL,
        head=HEAD,
        landmarks=HEAD_LANDMARKS,
        latents=[
            f"results/apps/completion/{{scan}}/{h}.pt"
            for h in apps_config().completion_hairstyles
        ],
        meshes=[
            f"results/apps/completion/{{scan}}/{h}.ply"
            for h in apps_config().completion_hairstyles
        ],
    output:
        png=report(
            "results/apps/completion/{scan}.png",
            caption="../report/apps_completion.rst",
            category="Applications",
            subcategory="Face completion",
        ),
    log:
        "logs/apps/completion/{scan}.log",
    benchmark:
        "benchmarks/apps/completion/{scan}.tsv"
    wildcard_constraints:
        scan=test_scan_regex(),
    conda:
        CONDA_ENV
    threads: 1
    resources:
        gpu=1,
    params:
        code=code_version("apps_completion_figure"),
        hairstyles=list(apps_config().completion_hairstyles),
        cfg=apps_params("completion_radius", *APPS_VIEW),
    script:
        "../scripts/apps_completion_figure.py"
