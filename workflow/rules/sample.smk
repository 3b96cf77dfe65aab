# SDF + colour samples: one npz per scan of the sheet, train and test alike.


rule sample:
    """Exact SDF + closest-point colour samples of one preprocessed head (model frame)."""
    input:
        head=HEAD,
        texture=HEAD_TEXTURE,
        landmarks=HEAD_LANDMARKS,
        transform=HEAD_TRANSFORM,
    output:
        SAMPLES,
    log:
        "logs/sample/{scan}.log",
    benchmark:
        "benchmarks/sample/{scan}.tsv"
    conda:
        CONDA_ENV
    threads: 2
    params:
        code=code_version("sample"),
        cfg=stage_config("sampling"),
    script:
        "../scripts/sample.py"
