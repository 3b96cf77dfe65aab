# Training: RefNet pretraining, then joint training on the split == train scans.
# Targets: targets.smk; input functions: inputs.smk and common.smk.


rule train:
    """Pretrain RefNet, then train the i3DMM on all split == train scans (DDP if processes > 1)."""
    input:
        samples=expand(SAMPLES, scan=TRAIN_SCANS),
    output:
        model=MODEL,
        index="results/model/index.json",
        losses="results/model/losses.csv",
        plot=report(
            "results/model/loss.png", caption="../report/loss.rst", category="Training"
        ),
    log:
        "logs/train/train.log",
    benchmark:
        "benchmarks/train/train.tsv"
    conda:
        CONDA_ENV
    threads: 64
    resources:
        gpu=1,
    params:
        code=code_version("train"),
        scans=train_scan_table(),
        model=stage_config("model"),
        train=stage_config("train"),
        resume="results/model/resume/last.pt",
    script:
        "../scripts/train.py"
