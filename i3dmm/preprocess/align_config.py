"""Settings of the rigid alignment (config section ``preprocess.align``), shared by the
synchronisation (:mod:`i3dmm.preprocess.align`) and its surface refinement
(:mod:`i3dmm.preprocess.icp`)."""

from __future__ import annotations

from dataclasses import dataclass

REFINE_METHODS = ("none", "icp")


@dataclass(frozen=True)
class AlignConfig:
    """Settings of the alignment and normalisation (config section ``preprocess.align``)."""

    #: Offset (mm) of the model origin from the mean face's landmark centroid, in the
    #: canonical axes (x left, y up, z forward): puts the origin near the head's centre.
    origin_offset_mm: tuple[float, float, float] = (0.0, -10.0, -85.0)
    #: Also use the ear landmarks (where visible in both scans of a pair) in the pairwise
    #: Procrustes problems; the paper uses the 8 face landmarks only (paper.yaml: false).
    use_ears: bool = True
    #: Rotation (degrees) about x applied after the eye/mouth frame, so that y follows the
    #: head's longitudinal axis rather than the face plane (positive tilts the face up).
    pitch_deg: float = 0.0
    #: Millimetres per model unit; null computes it from the training heads (see
    #: :func:`dataset_scale`).
    mm_per_unit: float | None = None
    #: If set (and ``mm_per_unit`` is null): the scale puts the mean face's outer eye corners
    #: this many units apart (the official frame: 0.3287, tarun738/i3DMM ``model/centroids.txt``),
    #: rounded to ``scale_step_mm``; null: the heads' extents fill the cube up to ``cube_margin``.
    eye_span_units: float | None = None
    #: Free space left inside the cube [-1, 1]^3 when the scale is computed (fraction): the
    #: training heads reach 1 - cube_margin, so a test head up to 1 / (1 - cube_margin) times
    #: the largest training head's reach fits (0.17: 20% larger along any axis).
    cube_margin: float = 0.17
    #: A computed ``mm_per_unit`` is rounded up to a multiple of this (mm), so adding scans
    #: rarely changes it.
    scale_step_mm: float = 10.0
    #: A scan keeps its previous transform unless a point of its face moved by more than
    #: this (mm) ... (adding one training subject to the 38-scan demo set moves the others by
    #: up to 0.1 mm / 0.05 deg through the mean face; 1 model unit is ~200 mm)
    tol_mm: float = 0.2
    #: ... or its rotation changed by more than this (degrees).
    tol_deg: float = 0.1
    #: Refinement after the landmark alignment: "icp" (pairwise ICP on the rigid face
    #: region, re-synchronised) or "none" (landmarks only, as in the paper).
    refine: str = "icp"
    #: Rigid face region: points within this fraction of the eye-to-chin distance of the
    #: centroid of the eye corners and the nose tip ...
    refine_radius: float = 0.45
    #: ... and no further than this fraction of it behind that centroid along the face
    #: direction.
    refine_depth: float = 0.2
    #: Voxel size (mm) the region's points are thinned to.
    refine_voxel_mm: float = 2.0
    #: Scale (mm) of the robust (Tukey) ICP kernel: residuals beyond it have no weight.
    refine_kernel_mm: float = 2.0
    #: Correspondences farther apart than this (mm) are ignored.
    refine_max_dist_mm: float = 6.0
    #: ICP iterations per pair.
    refine_iterations: int = 30
    #: Pairs refined by ICP: 0 every pair (n (n - 1) / 2 ICPs); k > 0 each scan with its k
    #: nearest scans (landmark distance after the landmark alignment) plus a spanning tree
    #: that keeps the pair graph connected (at most n k + n - 1 ICPs), see
    #: :func:`i3dmm.preprocess.pairs.pair_graph`. On the demo set 12 keeps the accuracy of
    #: every pair (same-head and different-head errors within their run-to-run spread).
    refine_neighbours: int = 12
    #: A pair's weight in the re-synchronisation is its ICP confidence (inliers / squared
    #: RMS residual) to this power. ICP between two different faces is biased by their shape
    #: difference, not only noisy, so the weights must fall faster than the inverse variance:
    #: on the demo set power 1 leaves 87% of the same-head pairs within 0.5 deg / 1 mm,
    #: power 2 all of them (max 0.33 deg).
    refine_weight_power: float = 2.0

    def check(self) -> None:
        if self.refine not in REFINE_METHODS:
            raise ValueError(
                f"preprocess.align.refine must be one of {REFINE_METHODS}, got {self.refine!r}"
            )
        for name in ("refine_radius", "refine_voxel_mm", "refine_kernel_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"preprocess.align.{name} must be > 0")
        if self.refine_depth < 0:
            raise ValueError("preprocess.align.refine_depth must be >= 0")
        if self.refine_max_dist_mm < self.refine_kernel_mm:
            raise ValueError("preprocess.align.refine_max_dist_mm must be >= refine_kernel_mm")
        if self.refine_weight_power < 0:
            raise ValueError("preprocess.align.refine_weight_power must be >= 0")
        if self.refine_neighbours < 0:
            raise ValueError("preprocess.align.refine_neighbours must be >= 0")
        if self.refine_iterations < 1:
            raise ValueError("preprocess.align.refine_iterations must be >= 1")
        if self.mm_per_unit is not None and self.mm_per_unit <= 0:
            raise ValueError("preprocess.align.mm_per_unit must be > 0")
        if self.eye_span_units is not None and not self.eye_span_units > 0:
            raise ValueError("preprocess.align.eye_span_units must be > 0")
        if not 0 <= self.cube_margin < 1:
            raise ValueError("preprocess.align.cube_margin must be in [0, 1)")
        if self.scale_step_mm <= 0:
            raise ValueError("preprocess.align.scale_step_mm must be > 0")
        if self.tol_mm < 0 or self.tol_deg < 0:
            raise ValueError("preprocess.align.tol_mm and tol_deg must be >= 0")
