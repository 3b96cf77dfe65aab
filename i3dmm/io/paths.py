"""Where the workflow writes its results: every path template that more than one place uses
(the rules, their input functions, the viewer, the benchmarks), defined once.

Templates are relative to the project folder (the working directory of a run) and carry
Snakemake-style wildcards: ``{scan}``, ``{method}``, ``{variant}``. ``ResultPaths().head``
is the template; ``.format(scan="s01_neutral_short")`` one scan's file.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ResultPaths:
    """The workflow's result files, as templates relative to the project folder."""

    #: Stand-in for the raw files of a scan whose sheet row names a missing file.
    missing: str = "results/missing/{scan}.flag"
    #: A per-scan step's failure record (step, error, what it depended on).
    failure: str = "results/failed/{scan}.json"
    #: The 16 landmarks lifted to the raw mesh (mm).
    lifted: str = "results/landmarks/{scan}.json"
    #: The cropped head and its per-corner texture colours.
    cropped: str = "results/cropped/{scan}.ply"
    cropped_texture: str = "results/cropped/{scan}_texture.npz"
    #: A scan's rigid transform (raw mm -> canonical mm), the dataset's scale, the face patches.
    align_record: str = "results/align/{scan}.json"
    align_summary: str = "results/align/summary.json"
    align_patches: str = "results/align/patches.npz"
    #: The watertight head in the unit cube, its landmarks, transform and texture.
    head: str = "results/preprocessed/{scan}/head.ply"
    head_landmarks: str = "results/preprocessed/{scan}/landmarks.json"
    head_transform: str = "results/preprocessed/{scan}/transform.json"
    head_texture: str = "results/preprocessed/{scan}/texture.npz"
    #: QA: per-scan render, the table and grid over all scans, every scan's status.
    qa_render: str = "results/qa/preprocess/{scan}.png"
    qa_table: str = "results/qa/preprocess.tsv"
    qa_grid: str = "results/qa/preprocess_grid.png"
    preprocess_status: str = "results/qa/preprocess_status.tsv"
    contact_sheet: str = "results/qa/contact_sheet.png"
    #: SDF + colour samples of one head.
    samples: str = "results/samples/{scan}.npz"
    #: The trained model.
    model: str = "results/model/model.pt"
    #: A fit: its codes, its mesh in the model frame and in the scan's frame (mm).
    fit_latents: str = "results/fits/{scan}/latents.pt"
    fit_mesh: str = "results/fits/{scan}/mesh.ply"
    fit_mesh_mm: str = "results/fits/{scan}/mesh_scan_mm.ply"
    #: Every method's mesh for a test scan (the fit's is ``fit_mesh``; the mean shape's has no
    #: scan).
    baseline_mesh: str = "results/baselines/{method}/{scan}/mesh.ply"
    mean_mesh: str = "results/baselines/mean/mesh.ply"
    #: One method's metrics on one test scan, and the tables over all of them.
    metrics: str = "results/metrics/{scan}/{method}.csv"
    reconstruction: str = "results/tables/reconstruction.csv"
    reconstruction_md: str = "results/tables/reconstruction.md"
    correspondence: str = "results/tables/correspondence.csv"
    landmark_transfer: str = "results/tables/landmark_transfer.csv"
    render: str = "results/renders/{scan}.png"
    #: An ablation variant's results mirror the full model's under this folder.
    ablation: str = "results/ablations/{variant}"

    def prediction(self, scan: str, method: str) -> str:
        """The mesh (model frame, vertex colours) that ``method`` predicts for ``scan``."""
        if method == "i3dmm":
            return self.fit_mesh.format(scan=scan)
        if method == "mean":
            return self.mean_mesh
        return self.baseline_mesh.format(method=method, scan=scan)

    def variant(self, template: str, variant: str) -> str:
        """``template`` (one of the full model's, under ``results/``) for an ablation variant."""
        if not template.startswith("results/"):
            raise ValueError(f"template: {template!r} is not under results/")
        return f"{self.ablation.format(variant=variant)}/{template.removeprefix('results/')}"
