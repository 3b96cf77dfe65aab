# What each stage produces when the whole workflow runs (rule all in workflow/Snakefile), from
# the scan sheet: no checkpoints, so a new test scan schedules only its own jobs.


def synth_targets():
    """The contact sheet; before the sheet exists, the sheet itself (the demo's `synth`)."""
    return [RESULTS.contact_sheet] if ALL_SCANS else [config["scans"]]


def preprocess_targets():
    if len(TRAIN_SCANS) < 2:
        return []
    return [RESULTS.qa_grid, RESULTS.qa_table]


def sample_targets():
    """One SDF + colour sample file per scan of the sheet (train and test)."""
    return expand(SAMPLES, scan=ALL_SCANS)


def train_targets():
    return [MODEL] if TRAIN_SCANS else []


def fit_targets():
    return expand(FIT_MESH, scan=TEST_SCANS)


def evaluate_targets():
    if not TEST_SCANS or not TRAIN_SCANS:
        return []
    return [
        RESULTS.reconstruction,
        RESULTS.reconstruction_md,
        *expand(RESULTS.render, scan=TEST_SCANS),
    ]


def apps_targets():
    if not TEST_SCANS or not TRAIN_SCANS:
        return []
    edit_scan = apps_scan("edit_scan")
    targets = [
        *[f"results/apps/texture_transfer/{a}/to_{b}.png" for a, b in apps_pairs()],
        "results/apps/edit/components.png",
        f"results/apps/edit/{edit_scan}/edits.png",
        "results/apps/samples/samples.png",
        "results/apps/annotation/annotation.png",
    ]
    if apps_has_truth():
        targets.append(RESULTS.correspondence)
    targets += [f"results/apps/completion/{s}.png" for s in apps_completion_scans()]
    return targets


def ablation_targets():
    if not TEST_SCANS or not TRAIN_SCANS or not ABLATION_VARIANTS:
        return []
    return ["results/tables/ablation.csv", "results/tables/ablation.md"]
