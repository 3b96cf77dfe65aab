"""Shared pieces of the applications: the ``apps`` config, fit codes, figure renders, loaders.

Every application module (:mod:`.texture`, :mod:`.correspondence`, :mod:`.annotation`,
:mod:`.editing`, :mod:`.samples`, :mod:`.completion`) takes loaded objects and returns arrays,
meshes, tables and images; its ``run_*`` functions do the file I/O through :mod:`i3dmm.io`.

Figures render a code pair in one of two ways (``apps.renderer``): ``raycast`` extracts the
mesh (coarse-to-fine marching cubes, :mod:`i3dmm.inference.extract`) and ray casts it
(:func:`i3dmm.render.render_mesh`, about 0.1 s for 512^2 pixels), ``spheretrace`` sphere traces
the networks (:mod:`i3dmm.inference.spheretrace`, exact but about 3 s per 64^2 tile on a CPU).
Both shade the same way (Blinn-Phong geometry, gamma on the colours).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from i3dmm.apps.latent import SampleRecipe, parse_edit
from i3dmm.contract import HAIRSTYLES
from i3dmm.geometry.transforms import apply
from i3dmm.inference.spheretrace import TraceConfig, orbit_camera

RENDERERS = ("raycast", "spheretrace")


@dataclass(frozen=True)
class ViewerConfig:
    """The interactive viewer (``i3dmm view``; section ``apps.viewer``)."""

    #: Address and port the server listens on (127.0.0.1: this machine only).
    host: str = "127.0.0.1"
    port: int = 8765
    #: A landmark is flagged when it lies further than this (mm) from where the alignment
    #: puts the mean face's landmark in the scan.
    flag_mm: float = 10.0
    #: Principal components per identity space with a slider on the Model page.
    components: int = 3
    #: Slider range in standard deviations (+-).
    slider_sigmas: float = 3.0
    #: Extraction grid of the Model page (cells per axis; coarse-to-fine from ``coarse``).
    resolution: int = 64
    coarse_resolution: int = 16
    #: Torch threads of the server (1: on a shared 2-core machine two threads oversubscribe
    #: and extract several times slower).
    threads: int = 1

    def check(self) -> None:
        if self.threads < 1:
            raise ValueError(f"apps.viewer.threads must be >= 1, got {self.threads}")
        if not 0 < self.port < 65536:
            raise ValueError(f"apps.viewer.port must be in 1..65535, got {self.port}")
        if self.flag_mm <= 0 or self.components < 1 or self.slider_sigmas <= 0:
            raise ValueError("apps.viewer: flag_mm > 0, components >= 1, slider_sigmas > 0")
        ratio = self.resolution / max(self.coarse_resolution, 1)
        if self.coarse_resolution < 2 or ratio != int(ratio) or int(ratio) & (int(ratio) - 1):
            raise ValueError(
                "apps.viewer.coarse_resolution must divide resolution by a power of two"
            )


@dataclass(frozen=True)
class AppsConfig:
    """Application settings (section ``apps`` of the config)."""

    #: Texture transfer pairs [A, B]: B's geometry with A's colours. Empty: the first test
    #: scans in turn (t0 -> t1, t1 -> t0).
    texture_pairs: tuple[tuple[str, str], ...] = ()
    #: Scan whose fit carries the one-shot annotation; "" = the first test scan.
    annotation_source: str = ""
    #: Ours (0 = the paper's nearest neighbour in reference space): where DeformNet folds
    #: several parts of a head onto one region of the reference, the annotation transfer takes,
    #: among the target points within this distance (mm) of the nearest one in reference space,
    #: the one nearest the annotated point in the normalised frame
    #: (i3dmm.inference.correspond.reference_match; bench/README.md, "landmark transfer").
    annotation_tie_mm: float = 1.0
    #: Scan edited for the figures and the edit targets; "" = the first test scan.
    edit_scan: str = ""
    #: Edits written as meshes (see :mod:`i3dmm.apps.latent` for the syntax).
    edits: tuple[str, ...] = ("geo_id:0:2", "col_id:0:2", "hairstyle:long", "cap:cap1")
    #: Principal components per identity space shown in the components figure ...
    grid_components: int = 2
    #: ... at these multiples of their standard deviation.
    grid_sigmas: tuple[float, ...] = (-2.0, 2.0)
    #: Random heads written by the ``apps`` target (and the default of ``i3dmm sample -n``).
    n_samples: int = 4
    #: Seed of the random heads.
    seed: int = 0
    #: Std of the random PCA weights: identity geometry, identity colour, expression
    #: (supplementary: 0.1, 0.1, 0.25).
    sample_geo_id_std: float = 0.1
    sample_col_id_std: float = 0.1
    sample_expression_std: float = 0.25
    #: Test scans completed from their face only; empty = the first test scan.
    completion_scans: tuple[str, ...] = ()
    #: Face-only scan: samples within this radius (model units) of the nose tip.
    completion_radius: float = 0.5
    #: Hairstyles each face is completed with.
    completion_hairstyles: tuple[str, ...] = HAIRSTYLES
    #: Weight of the regulariser |geoH - h|^2 + |colH - c|^2 towards the chosen hairstyle.
    completion_weight: float = 1.0
    #: Generator truth folder (template correspondences, true landmarks); "" = no evaluation.
    truth: str = "results/synth/truth"
    #: Correspondence evaluation region of the source fits: "face" or "head".
    region: str = "face"
    #: Points without a counterpart within this template distance (mm) are not evaluated.
    max_template_gap_mm: float = 5.0
    #: Source points on more than this share of hair that the template does not have (truth
    #: ``extra_hair``, e.g. long hair beside the jaw, whose truth is the skin under it) are not
    #: evaluated; 1.0 evaluates them too.
    max_extra_hair: float = 0.05
    #: Fit vertices used per source in the correspondence evaluation (subsampled, seeded).
    max_points: int = 4000
    #: Square image size (pixels) of the figures' tiles, camera distance and field of view.
    image_size: int = 256
    distance: float = 4.2
    fov_deg: float = 30.0
    #: How figures are rendered: "raycast" (extracted mesh) or "spheretrace" (the networks).
    renderer: str = "raycast"
    #: Extraction grid of the ray-cast figures (cells per axis, coarse-to-fine from
    #: ``mesh_coarse_resolution``).
    mesh_resolution: int = 64
    mesh_coarse_resolution: int = 16
    #: bf16 autocast of the networks (normals in fp32) where the device runs bf16 natively:
    #: ~5x faster on AMX CPUs; fp32 elsewhere.
    autocast: bool = True
    #: Sphere tracing and shading (the shading also applies to the ray-cast figures).
    trace: TraceConfig = field(default_factory=TraceConfig)
    #: The interactive viewer.
    viewer: ViewerConfig = field(default_factory=ViewerConfig)

    def check(self) -> None:
        for spec in self.edits:
            parse_edit(spec)
        bad = [h for h in self.completion_hairstyles if h not in HAIRSTYLES]
        if bad:
            raise ValueError(f"apps.completion_hairstyles: unknown hairstyles {bad}")
        if self.annotation_tie_mm < 0:
            raise ValueError(f"apps.annotation_tie_mm must be >= 0, got {self.annotation_tie_mm}")
        if self.region not in ("face", "head"):
            raise ValueError(f"apps.region must be 'face' or 'head', got {self.region!r}")
        if self.image_size < 8 or self.distance <= 0 or not 0 < self.fov_deg < 180:
            raise ValueError("apps.image_size must be >= 8, distance > 0, fov_deg in (0, 180)")
        if self.renderer not in RENDERERS:
            raise ValueError(f"apps.renderer must be one of {RENDERERS}, got {self.renderer!r}")
        if self.n_samples < 0 or self.grid_components < 1 or not self.grid_sigmas:
            raise ValueError("apps.n_samples >= 0, grid_components >= 1, grid_sigmas non-empty")
        if self.completion_radius <= 0 or self.completion_weight < 0:
            raise ValueError("apps.completion_radius must be > 0, completion_weight >= 0")
        if self.max_template_gap_mm <= 0 or self.max_points < 1:
            raise ValueError("apps.max_template_gap_mm must be > 0, max_points >= 1")
        if not 0 <= self.max_extra_hair <= 1:
            raise ValueError(f"apps.max_extra_hair must be in [0, 1], got {self.max_extra_hair}")
        self.recipe().check()
        self.mesh_extract().check()
        self.trace.check()
        self.viewer.check()

    def recipe(self) -> SampleRecipe:
        return SampleRecipe(
            self.sample_geo_id_std, self.sample_col_id_std, self.sample_expression_std
        )

    def mesh_extract(self):
        """The :class:`i3dmm.inference.extract.ExtractConfig` of the ray-cast figures."""
        from i3dmm.inference.extract import ExtractConfig

        return ExtractConfig(
            resolution=self.mesh_resolution,
            coarse_resolution=self.mesh_coarse_resolution,
            autocast=self.autocast,
        )


def fit_codes(record: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """``results/fits/{scan}/latents.pt`` contents -> z_geo (Dg,), z_col (Dc,) float32 CPU."""
    if not isinstance(record, dict) or "z_geo" not in record or "z_col" not in record:
        raise ValueError("a fit record must be a dict with 'z_geo' and 'z_col'")
    return (
        torch.as_tensor(record["z_geo"], dtype=torch.float32).reshape(-1).cpu(),
        torch.as_tensor(record["z_col"], dtype=torch.float32).reshape(-1).cpu(),
    )


# ---------------------------------------------------------------------------------------------
# Rendering


def shade_render(render, camera, trace: TraceConfig) -> tuple[np.ndarray, np.ndarray]:
    """A ray-cast :class:`i3dmm.render.Render` shaded as the sphere tracer does: grey
    Blinn-Phong geometry and ``albedo ** gamma`` colour -> two (H, W, 3) float32 in [0, 1]."""
    from i3dmm.inference.spheretrace import blinn_phong, world_light

    m = render.mask
    geo = np.ones((*m.shape, 3), dtype=np.float32)
    col = np.ones((*m.shape, 3), dtype=np.float32)
    if m.any():
        inten = blinn_phong(render.normal[m], render.view[m], world_light(camera, trace), trace)
        geo[m] = np.clip(trace.albedo * inten, 0.0, 1.0)[:, None]
        col[m] = np.clip(render.albedo[m], 0.0, 1.0) ** trace.gamma
    return geo, col


def recolored(model, mesh, z_geo, z_col, device="cpu", autocast: bool = False):
    """A model-frame mesh of geometry code ``z_geo`` with the ColorNet colours of ``z_col`` at
    its vertices (a new ``trimesh.Trimesh``): a colour edit without a new extraction
    (``autocast`` as ``extract.autocast``, for the colours an extraction would give)."""
    from i3dmm.inference.extract import colored_mesh, model_fns, vertex_colors

    _, color_fn = model_fns(model, z_geo, z_col, device=device, autocast=autocast)
    return colored_mesh(mesh.vertices, mesh.faces, vertex_colors(color_fn, mesh.vertices))


def code_mesh(model, z_geo, z_col, cfg: AppsConfig, device="cpu"):
    """The coloured model-frame mesh the ray-cast figures show for the codes."""
    from i3dmm.inference.extract import extract_model_mesh

    return extract_model_mesh(model, z_geo, z_col, cfg.mesh_extract(), device)[0]


def render_mesh_views(mesh, cfg: AppsConfig, yaw_deg: float = 0.0) -> tuple:
    """(geometry, colour) ray-cast renders of a coloured model-frame mesh, shaded as the
    sphere tracer does, (S, S, 3) uint8 each (white for an empty mesh)."""
    from i3dmm.render import render_mesh, to_uint8

    s = cfg.image_size
    if len(mesh.faces) == 0:
        blank = np.full((s, s, 3), 255, np.uint8)
        return blank, blank.copy()
    cam = orbit_camera(yaw_deg, 0.0, cfg.distance, cfg.fov_deg, s, s)
    geo, col = shade_render(render_mesh(mesh, cam, s, s), cam, cfg.trace)
    return to_uint8(geo), to_uint8(col)


def render_codes(
    model, z_geo, z_col, cfg: AppsConfig, yaw_deg: float = 0.0, device="cpu", mesh=None
):
    """(geometry, colour) renders of codes with ``cfg.renderer``, (S, S, 3) uint8 each.

    ``raycast`` renders ``mesh`` when given (the codes' mesh, already extracted), else
    extracts it; ``spheretrace`` traces the networks and ignores ``mesh``."""
    from i3dmm.inference.spheretrace import model_torch_fns, render_views
    from i3dmm.render import to_uint8

    if cfg.renderer == "raycast":
        if mesh is None:
            mesh = code_mesh(model, z_geo, z_col, cfg, device)
        return render_mesh_views(mesh, cfg, yaw_deg)
    s = cfg.image_size
    cam = orbit_camera(yaw_deg, 0.0, cfg.distance, cfg.fov_deg, s, s)
    sdf_fn, color_fn = model_torch_fns(model, z_geo, z_col, autocast=cfg.autocast)
    exact_sdf, _ = model_torch_fns(model, z_geo, None)
    geo, col, _ = render_views(sdf_fn, color_fn, cam, s, s, cfg.trace, device, exact_sdf)
    return to_uint8(geo), to_uint8(col)


def mesh_view(mesh, size: int, cfg: AppsConfig | None = None) -> np.ndarray:
    """Front ray-cast view of a model-frame mesh (looking along -z), (size, size, 3) uint8."""
    from i3dmm.render import render_mesh

    cfg = cfg or AppsConfig()
    cam = orbit_camera(0.0, 0.0, cfg.distance, cfg.fov_deg, size, size)
    return render_mesh(mesh, cam, size, size).image()


def labelled(img: np.ndarray, text: str) -> np.ndarray:
    from i3dmm.render import put_label

    return put_label(img, text)


# ---------------------------------------------------------------------------------------------
# Loading


def load_model(model_path, device):
    from i3dmm.model.checkpoint import load_checkpoint

    return load_checkpoint(model_path, device)


def load_codes(path) -> tuple[torch.Tensor, torch.Tensor]:
    from i3dmm import io

    return fit_codes(io.load_torch(path))


def raw_in_model_frame(raw_mesh, transform: dict) -> np.ndarray:
    """Raw-scan vertices (R, 3) in the model frame (``transform.json`` matrix)."""

    return apply(np.asarray(transform["matrix"]), np.asarray(raw_mesh.vertices))


def scan_inputs(paths: dict) -> dict:
    """Fit codes, fit mesh, transform, model-frame landmarks and raw mesh of one scan
    (``paths``: ``latents``, ``mesh``, ``transform``, ``landmarks``, ``raw``)."""
    from i3dmm import io

    transform = io.read_json(paths["transform"])
    raw = io.load_mesh(paths["raw"])
    return {
        "codes": load_codes(paths["latents"]),
        "mesh": io.load_mesh(paths["mesh"]),
        "transform": transform,
        "landmarks": io.read_landmarks(paths["landmarks"]),
        "raw": raw,
        "raw_model": raw_in_model_frame(raw, transform),
    }


def as_paths(value) -> list[str]:
    """A path or a list of paths -> list of str (Snakemake hands a one-file list as a str)."""
    if isinstance(value, str | bytes) or not hasattr(value, "__iter__"):
        return [str(value)]
    return [str(v) for v in value]
