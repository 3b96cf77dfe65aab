"""Semantic editing: the principal components figure and edits of fitted codes (meshes and
before/after figures)."""

from __future__ import annotations

import numpy as np
import torch

from i3dmm.apps.common import (
    AppsConfig,
    code_mesh,
    labelled,
    load_codes,
    load_model,
    recolored,
    render_codes,
)
from i3dmm.apps.latent import (
    Edit,
    LatentSpace,
    apply_edit,
    latent_space_from_checkpoint,
    parse_edit,
)


def edit_fit(space: LatentSpace, z_geo, z_col, specs: list[str]):
    """Apply edits one after the other to fitted codes -> z_geo (Dg,), z_col (Dc,) float32."""
    zg = np.asarray(z_geo, dtype=np.float64)
    zc = np.asarray(z_col, dtype=np.float64)
    for spec in specs:
        zg, zc = apply_edit(zg, zc, parse_edit(spec), space)
    return torch.as_tensor(zg, dtype=torch.float32), torch.as_tensor(zc, dtype=torch.float32)


def _pc_tiles(model, space: LatentSpace, z_geo, z_col, cfg: AppsConfig, device, fit_mesh) -> list:
    """Identity-geometry PCs (geometry renders), identity-colour PCs (colour renders)."""
    tiles = []
    # colour edits keep the geometry: the ray-cast figure recolours the fit's mesh
    if cfg.renderer == "raycast" and fit_mesh is None:
        fit_mesh = code_mesh(model, z_geo, z_col, cfg, device)
    for kind in ("geo_id", "col_id"):
        n_pc = min(cfg.grid_components, len(space.pca(kind).components))
        for k in range(n_pc):
            for s in cfg.grid_sigmas:
                zg, zc = apply_edit(z_geo, z_col, Edit(kind, component=k, sigmas=s), space)
                mesh = None
                if kind == "col_id" and fit_mesh is not None:
                    mesh = recolored(model, fit_mesh, zg, zc, device)
                geo, col = render_codes(model, zg, zc, cfg, device=device, mesh=mesh)
                tiles.append(labelled(geo if kind == "geo_id" else col, f"{kind} {k} {s:+g}sd"))
    return tiles


def components_figure(
    ckpt, z_geo, z_col, cfg: AppsConfig, device="cpu", fit_mesh=None
) -> np.ndarray:
    """The supplementary's "principal components" grid around one fitted scan.

    Rows: identity-geometry PCs (geometry renders), identity-colour PCs (colour renders), at
    ``cfg.grid_sigmas``; then the expressions (geometry) and the hairstyles (colour), one
    tile each. ``fit_mesh`` (the fit's mesh, model frame) spares the ray-cast colour rows an
    extraction. Returns (H, W, 3) uint8.
    """
    from i3dmm.render import tile_images

    space = latent_space_from_checkpoint(ckpt)
    cols = max(len(cfg.grid_sigmas), 1)
    tiles = _pc_tiles(ckpt.model, space, z_geo, z_col, cfg, device, fit_mesh)
    semantic = [Edit("expression", name=e) for e in space.expressions]
    semantic += [Edit("hairstyle", name=h) for h in space.hairstyles]
    for k, e in enumerate(semantic):
        zg, zc = apply_edit(z_geo, z_col, e, space)
        geo, col = render_codes(ckpt.model, zg, zc, cfg, yaw_deg=30.0, device=device)
        tiles.append(labelled(geo if e.kind == "expression" else col, e.name))
        if k == len(space.expressions) - 1 and len(tiles) % cols:
            tiles += [np.full_like(geo, 255)] * (cols - len(tiles) % cols)
    return tile_images(tiles, cols=cols)


def run_components(
    *, model_path, latents_path, out_png, cfg: AppsConfig, device="cpu", mesh_path=None
) -> None:
    """The principal components figure around one fitted scan (``mesh_path``: its mesh)."""
    from i3dmm import io

    ckpt = load_model(model_path, device)
    zg, zc = load_codes(latents_path)
    fit_mesh = io.load_mesh(mesh_path) if mesh_path else None
    figure = components_figure(ckpt, zg.numpy(), zc.numpy(), cfg, device, fit_mesh)
    io.write_image(out_png, figure)


def run_edits(
    *,
    model_path,
    latents_path,
    specs: list[str],
    out_meshes: list[str],
    out_png,
    cfg: AppsConfig,
    extract_cfg,
    device="cpu",
    mesh_path=None,
) -> None:
    """Each edit of ``specs`` applied (alone) to a fitted scan -> a coloured mesh (model frame)
    per edit, and a figure: the fit (``mesh_path``: its mesh), then every edit (colour and
    geometry renders). An edit that leaves the geometry code as it is recolours the fit's mesh
    (``mesh_path``, extracted with the same ``extract_cfg``) instead of extracting it again."""
    from i3dmm import io
    from i3dmm.inference.extract import extract_model_mesh
    from i3dmm.render import tile_images

    if len(specs) != len(out_meshes):
        raise ValueError("one output mesh per edit is needed")
    ckpt = load_model(model_path, device)
    space = latent_space_from_checkpoint(ckpt)
    zg, zc = load_codes(latents_path)
    fit_mesh = io.load_mesh(mesh_path) if mesh_path else None
    geo, col = render_codes(ckpt.model, zg, zc, cfg, yaw_deg=20, device=device, mesh=fit_mesh)
    tiles = [[labelled(col, "fit"), geo]]
    for spec, out in zip(specs, out_meshes, strict=True):
        g, c = edit_fit(space, zg, zc, [spec])
        if fit_mesh is not None and torch.equal(g, zg):
            mesh = recolored(ckpt.model, fit_mesh, g, c, device, extract_cfg.autocast)
        else:
            mesh, _ = extract_model_mesh(ckpt.model, g, c, extract_cfg, device)
        io.write_mesh(out, mesh)
        geo, col = render_codes(ckpt.model, g, c, cfg, yaw_deg=20, device=device, mesh=mesh)
        tiles.append([labelled(col, spec), geo])
    io.write_image(out_png, tile_images([t[0] for t in tiles] + [t[1] for t in tiles], len(tiles)))


def run_edit(
    *,
    model_path,
    latents_path,
    specs: list[str],
    out_mesh,
    cfg: AppsConfig,
    extract_cfg,
    out_png=None,
    device="cpu",
) -> None:
    """``i3dmm edit``: all ``specs`` applied in turn to one fitted scan -> one coloured mesh
    (model frame), and optionally a before/after render (colour over geometry)."""
    from i3dmm import io
    from i3dmm.inference.extract import extract_model_mesh
    from i3dmm.render import tile_images

    if not specs:
        raise ValueError("specs must name at least one edit")
    ckpt = load_model(model_path, device)
    zg, zc = load_codes(latents_path)
    g, c = edit_fit(latent_space_from_checkpoint(ckpt), zg, zc, list(specs))
    mesh, _ = extract_model_mesh(ckpt.model, g, c, extract_cfg, device)
    io.write_mesh(out_mesh, mesh)
    if out_png:
        before = render_codes(ckpt.model, zg, zc, cfg, yaw_deg=20, device=device)
        after = render_codes(ckpt.model, g, c, cfg, yaw_deg=20, device=device, mesh=mesh)
        tiles = [before[1], labelled(after[1], " ".join(specs)), before[0], after[0]]
        io.write_image(out_png, tile_images(tiles, cols=2))
