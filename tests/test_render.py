"""Ray-cast renderer: known colours, analytic depth, camera conventions."""

import numpy as np
import pytest
import trimesh
from PIL import Image

from i3dmm.geometry.colors import bilinear_sample
from i3dmm.render import (
    draw_points,
    look_at_camera,
    render_mesh,
    tile_images,
)


def _quad(z: float, size: float = 2.0) -> trimesh.Trimesh:
    s = size / 2
    v = np.array([[-s, -s, z], [s, -s, z], [s, s, z], [-s, s, z]], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    return trimesh.Trimesh(v, f, process=False)


def _textured_quad(z: float, texture: np.ndarray) -> trimesh.Trimesh:
    mesh = _quad(z)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(texture))
    return mesh


def test_look_at_camera_conventions():
    cam = look_at_camera([0, 0, 5], [0, 0, 0], [0, 1, 0], 60.0, 101, 81)
    assert np.allclose(cam.center(), [0, 0, 5])
    # target projects to the principal point; +x world is to the right, +y world up (row down)
    px = cam.project(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]))
    assert np.allclose(px[0], [50, 40])
    assert px[1, 0] > 50 and np.isclose(px[1, 1], 40)
    assert px[2, 1] < 40 and np.isclose(px[2, 0], 50)
    f = 40.5 / np.tan(np.radians(30))
    assert np.isclose(cam.K[1, 1], f)
    with pytest.raises(ValueError, match="up"):
        look_at_camera([0, 0, 5], [0, 0, 0], [0, 0, 1], 60.0, 10, 10)


def test_quad_depth_is_plane_distance_and_uniform_colour():
    mesh = _quad(0.0)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=[[30, 200, 90, 255]] * 4)
    cam = look_at_camera([0, 0, 3], [0, 0, 0], [0, 1, 0], 30.0, 64, 64)
    r = render_mesh(mesh, cam, 64, 64, ambient=0.2)
    assert r.mask.all()  # the quad covers the whole view (half-size 0.8 at distance 3)
    assert np.allclose(r.depth, 3.0, atol=1e-5)
    assert np.allclose(r.albedo, np.array([30, 200, 90]) / 255.0, atol=1e-6)
    # head light on a plane: shading = ambient + (1 - ambient) cos(angle of the ray)
    centre = r.rgb[31:33, 31:33].mean((0, 1))
    assert np.allclose(centre, np.array([30, 200, 90]) / 255.0, atol=2e-3)
    assert r.rgb[0, 0].sum() < centre.sum()
    assert set(np.unique(r.triangle)) == {0, 1}


def test_sphere_depth_matches_analytic_distance():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    cam = look_at_camera([0, 0, 4], [0, 0, 0], [0, 1, 0], 40.0, 65, 65)
    r = render_mesh(sphere, cam, 65, 65)
    assert not r.mask[0, 0] and np.isinf(r.depth[0, 0]) and r.triangle[0, 0] == -1
    assert np.isclose(r.depth[32, 32], 3.0, atol=2e-3)
    # every hit: ray-sphere intersection distance, times the cosine to the optical axis
    ii, jj = np.nonzero(r.mask)
    o, d = cam.rays(np.stack([jj, ii], axis=1).astype(float))
    b = np.sum(o * d, axis=1)
    disc = b**2 - (np.sum(o * o, axis=1) - 1.0)
    inside = disc > 0.05  # away from the silhouette, where the facets matter most
    t = -b - np.sqrt(np.maximum(disc, 0))
    z = t * (d @ cam.R[2])
    assert np.allclose(r.depth[ii, jj][inside], z[inside], atol=5e-3)
    # silhouette radius: sin(theta) = 1/4
    assert (
        abs(r.mask.sum() - np.pi * (32 / np.tan(np.radians(20)) * np.tan(np.arcsin(0.25))) ** 2)
        < 60
    )


def test_textured_quad_shows_its_texture_with_bilinear_lookup():
    tex = np.zeros((2, 2, 3), dtype=np.uint8)
    tex[0, 0] = (255, 0, 0)  # top-left  (uv 0,1)
    tex[0, 1] = (0, 255, 0)  # top-right (uv 1,1)
    tex[1, 0] = (0, 0, 255)  # bottom-left (uv 0,0)
    tex[1, 1] = (255, 255, 255)
    mesh = _textured_quad(0.0, tex)
    cam = look_at_camera([0, 0, 10], [0, 0, 0], [0, 1, 0], 8.0, 100, 100)  # quad covers view
    r = render_mesh(mesh, cam, 100, 100)
    assert r.mask.all()
    # image top-left shows the texture's top-left texel (red), bottom-left blue
    assert np.allclose(r.albedo[2, 2], [1, 0, 0], atol=0.02)
    assert np.allclose(r.albedo[97, 2], [0, 0, 1], atol=0.02)
    assert np.allclose(r.albedo[2, 97], [0, 1, 0], atol=0.02)
    # the middle is the average of the four texels
    assert np.allclose(r.albedo[49:51, 49:51].mean((0, 1)), [0.5, 0.5, 0.5], atol=0.03)


def test_sample_texture_bilinear_and_repeating():
    img = np.array([[[0.0], [10.0]], [[20.0], [30.0]]])  # (2, 2, 1); row 0 is the top (v = 1)
    uv = np.array([[0.25, 0.75], [0.75, 0.75], [0.5, 0.5], [-1.0, 2.0]])
    out = bilinear_sample(img, uv)[:, 0]
    # UVs outside [0, 1] repeat (the OBJ/glTF default): (-1, 2) is (0, 0), the bottom left
    assert np.allclose(out, [0.0, 10.0, 15.0, 20.0])
    with pytest.raises(ValueError, match="uv"):
        bilinear_sample(img, np.zeros((3, 3)))


def test_draw_points_and_tiles():
    img = np.zeros((20, 30, 3), dtype=np.uint8)
    out = draw_points(img, np.array([[10.0, 5.0], [np.nan, 1.0], [100.0, 100.0]]), radius=2)
    assert img.sum() == 0  # input untouched
    assert tuple(out[5, 10]) == (255, 0, 0) and tuple(out[5, 12]) == (255, 0, 0)
    assert out[5, 13].sum() == 0 and out[0, 0].sum() == 0
    grid = tile_images([out, img, img], cols=2, pad=1)
    assert grid.shape == (2 * 21 + 1, 2 * 31 + 1, 3)
    assert tuple(grid[6, 11]) == (255, 0, 0)


def test_pixel_rays_match_camera_rays():
    from i3dmm.render import pixel_rays

    cam = look_at_camera([1.0, 2.0, 5.0], [0, 0.5, 0], [0, 1, 0], 50.0, 7, 5)
    jj, ii = np.meshgrid(np.arange(7), np.arange(5))
    _, d = cam.rays(np.stack([jj.ravel(), ii.ravel()], axis=1).astype(float))
    assert np.allclose(pixel_rays(cam, 7, 5), d)


def test_front_camera_faces_the_face_3d_landmarks():
    from i3dmm.contract import RawLandmarks
    from i3dmm.render import front_camera

    head = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    # a face on the sphere's +x side: eyes above the mouth, the subject's right at -z... in
    # any case the camera must sit on the +x side, looking at the face, up = +y
    face = np.array(
        [
            [90, 20, 40],
            [95, 20, 15],
            [95, 20, -15],
            [90, 20, 40 - 80],
            [100, -10, 0],
            [92, -40, 20],
            [92, -40, -20],
            [85, -70, 0],
        ],
        dtype=float,
    )
    lm = RawLandmarks("mm", face, None, None, None, np.full((8, 3), np.nan))
    cam = front_camera(head, lm, 64, 80)
    assert cam.center()[0] > 200 and abs(cam.center()[1]) < 80
    px = cam.project(face)
    assert (px[:4, 1] < px[5:7, 1].min()).all()  # eyes above the mouth in the image
    assert ((px >= 0) & (px < [64, 80])).all()
    # with a camera in the landmarks, it is used (rescaled to the requested size)
    cam0 = look_at_camera([0, 0, 500], [0, 0, 0], [0, 1, 0], 40.0, 128, 160)
    lm2 = RawLandmarks("mm", None, np.zeros((8, 2)), "x.png", cam0, np.full((8, 3), np.nan))
    cam2 = front_camera(head, lm2, 64, 80)
    assert np.allclose(cam2.project(face), (cam0.project(face) - [63.5, 79.5]) / 2 + [31.5, 39.5])


def test_long_labels_wrap_inside_the_image():
    from i3dmm.render import put_label

    blank = np.full((80, 120, 3), 255, dtype=np.uint8)
    ink = put_label(blank, "Independently trained color and geometry").min(axis=2) < 128
    rows, cols = np.nonzero(ink)
    assert cols.max() < 120 - 2  # nothing cut at the right edge
    assert rows.max() - rows.min() > 15  # more than one line
    short = put_label(blank, "i3DMM").min(axis=2) < 128
    assert np.ptp(np.nonzero(short)[0]) < 12  # one line


def test_sphere_normals_point_radially_and_views_are_the_rays():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    cam = look_at_camera([0, 0, 4], [0, 0, 0], [0, 1, 0], 40.0, 65, 65)
    r = render_mesh(sphere, cam, 65, 65)
    ii, jj = np.nonzero(r.mask)
    hit = cam.center() + (r.depth[ii, jj] / (r.view[ii, jj] @ cam.R[2]))[:, None] * r.view[ii, jj]
    cos = np.sum(r.normal[ii, jj] * hit, axis=1) / np.linalg.norm(hit, axis=1)
    assert cos.min() > 0.995  # smooth normals of a sphere: the radial direction
    assert np.allclose(np.linalg.norm(r.view.reshape(-1, 3), axis=1), 1.0, atol=1e-5)
    assert np.allclose(r.normal[~r.mask], 0.0)
    assert np.allclose(r.normal[32, 32], [0, 0, 1], atol=1e-2)
