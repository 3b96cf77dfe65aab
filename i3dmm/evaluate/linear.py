"""Linear-model baselines on meshes: the PCA model (c) fitted to a test head, and a linear
3DMM from a file (d), fitted like the paper's FLAME fit.

The paper compares i3DMM with FLAME and BFM fitted by landmarks + ICP (supplementary, "Linear
model fitting"). This baseline does the same with any linear head model given as an ``.npz``
file (config ``evaluate.linear_model``); it needs no generator truth, so it also runs on real
scans. The file holds:

* ``mean`` (V, 3): the mean (neutral) head, any unit (the fit's similarity absorbs it);
* ``modes`` (K, V, 3): shape modes scaled by their standard deviation, so a head is
  ``mean + sum_k w_k modes[k]`` with ``w ~ N(0, 1)``;
* ``faces`` (F, 3): triangles of the region to fit (e.g. the skin only);
* ``landmarks`` (8,) or (16,): vertex ids of the 8 face landmarks in our order (right eye
  outer, right eye inner, left eye inner, left eye outer, nose tip, mouth right, mouth left,
  chin; left/right are the subject's), then optionally the 8 ear landmarks (left ear top,
  bottom, front, back, then the right ear's; -1 where the model has none);
* optional ``color_mean`` (V, 3) in [0, 1] and ``color_modes`` (Kc, V, 3) scaled like
  ``modes``; without them the fit is grey.

The fit (:func:`i3dmm.evaluate.baselines.fit_pca_model` with ``similarity=True``): similarity
Procrustes of the model's mean landmarks onto the scan's, then ICP iterations that refit scale,
rotation, translation (ours: the supplementary keeps scale and translation from the start, which
needs a model in the scan's units) and the coefficients (Tikhonov-regularised with weight
``linear_regularisation`` on sum w_k^2, landmark weight ``pca_landmark_weight``, the
supplementary's w_l).
"""

from __future__ import annotations

import numpy as np

from i3dmm.evaluate.baselines import PcaFit, PcaModel, fit_pca_model
from i3dmm.evaluate.metrics import sample_surface
from i3dmm.geometry.colors import mesh_color_source

#: Grey of a model without colour, in [0, 1].
NO_COLOR = 0.5


def linear_model(arrays) -> PcaModel:
    """A linear head model file's arrays (see the module docstring) -> :class:`PcaModel`."""
    for key in ("mean", "modes", "faces", "landmarks"):
        if key not in arrays:
            raise ValueError(f"linear model file lacks array {key!r}")
    mean = np.asarray(arrays["mean"], float)
    modes = np.asarray(arrays["modes"], float)
    faces = np.asarray(arrays["faces"], np.int64)
    lm = np.asarray(arrays["landmarks"], np.int64).reshape(-1)
    v = len(mean)
    if mean.ndim != 2 or mean.shape[1] != 3 or modes.ndim != 3 or modes.shape[1:] != (v, 3):
        raise ValueError(
            f"linear model: mean must be (V, 3), modes (K, V, 3), got {mean.shape}"
            f" and {modes.shape}"
        )
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= v:
        raise ValueError("linear model: faces must be (F, 3) vertex ids of the mean")
    if len(lm) not in (8, 16) or lm[:8].min() < 0 or lm.max() >= v:
        raise ValueError("linear model: landmarks must be 8 or 16 vertex ids (8 face first)")
    if "color_mean" in arrays:
        cmean = np.asarray(arrays["color_mean"], float)
        cmodes = np.asarray(arrays.get("color_modes", np.zeros((0, v, 3))), float)
        if cmean.shape != (v, 3) or cmodes.ndim != 3 or cmodes.shape[1:] != (v, 3):
            raise ValueError("linear model: color_mean must be (V, 3), color_modes (Kc, V, 3)")
    else:
        cmean, cmodes = np.full((v, 3), NO_COLOR), np.zeros((0, v, 3))
    return PcaModel(
        mean=mean,
        basis=modes,
        std=np.ones(len(modes)),
        color_mean=cmean,
        color_basis=cmodes,
        color_std=np.ones(len(cmodes)),
        faces=faces,
        landmark_vertices=lm,
    )


def fit_linear_model(
    model: PcaModel,
    points: np.ndarray,
    colors: np.ndarray | None,
    landmarks: np.ndarray,
    iterations: int,
    landmark_weight: float,
    regularisation: float,
) -> PcaFit:
    """Fit a file's linear model to scan points (N, 3) (colours (N, 3) in [0, 1] or None)
    with landmarks (>= 8, 3), scale, rotation, translation and coefficients free."""
    has_color = len(model.color_std) > 0
    return fit_pca_model(
        model,
        points,
        colors if has_color else None,
        landmarks,
        iterations,
        landmark_weight,
        regularisation,
        similarity=True,
    )


def linear_baseline(
    model: PcaModel, test_mesh, test_landmarks: np.ndarray, cfg, head_texture: dict | None = None
):
    """Baseline (d) on a test mesh (model frame); ``cfg`` an
    :class:`~i3dmm.evaluate.metrics.EvaluateConfig`, ``head_texture`` the head's texture file
    (see :func:`fitted_mesh`). Returns (``trimesh.Trimesh`` with vertex colours,
    :class:`PcaFit`)."""
    return fitted_mesh(
        model,
        test_mesh,
        cfg,
        lambda pts, pcol: fit_linear_model(
            model,
            pts,
            pcol,
            test_landmarks,
            cfg.linear_iterations,
            cfg.pca_landmark_weight,
            cfg.linear_regularisation,
        ),
        head_texture,
    )


def pca_baseline(
    model: PcaModel, test_mesh, test_landmarks: np.ndarray, cfg, head_texture: dict | None = None
):
    """Baseline (c): fit ``model`` to a test mesh (model frame) by ICP; ``cfg`` an
    :class:`~i3dmm.evaluate.metrics.EvaluateConfig`, ``head_texture`` the head's texture file
    (see :func:`fitted_mesh`). Returns (``trimesh.Trimesh`` with vertex colours,
    :class:`PcaFit`)."""
    return fitted_mesh(
        model,
        test_mesh,
        cfg,
        lambda pts, pcol: fit_pca_model(
            model,
            pts,
            pcol,
            test_landmarks,
            cfg.pca_iterations,
            cfg.pca_landmark_weight,
            cfg.pca_regularisation,
        ),
        head_texture,
    )


def fitted_mesh(model: PcaModel, test_mesh, cfg, fit_points, head_texture: dict | None = None):
    """Sample a test mesh (``cfg.points`` points with its colours, seed ``cfg.seed``), fit a
    linear model with ``fit_points(points (N, 3), colours (N, 3) | None) -> PcaFit``; returns
    (the fit as a ``trimesh.Trimesh`` with vertex colours, the :class:`PcaFit`). The points'
    colours come from ``head_texture`` (a preprocessed head's texture file, as the metrics read
    it) where it has an image, else from the mesh's texture or vertex colours."""
    from i3dmm.inference.extract import colored_mesh

    cols = mesh_color_source(test_mesh, head_texture)
    pts, pcol = sample_surface(test_mesh.vertices, test_mesh.faces, cfg.points, cfg.seed, cols)
    fit = fit_points(pts, pcol)
    rgb = (np.clip(fit.colors, 0, 1) * 255 + 0.5).astype(np.uint8)
    return colored_mesh(fit.verts, model.faces, rgb), fit
