"""Landmark lifting (2D pixels -> 3D mesh points) and optional dlib face landmark detection.

The paper detects dlib's 68 face landmarks on the front image, keeps 8 of them (eye corners,
nose tip, mouth corners, chin) and transfers them onto the mesh; ear landmarks are annotated in
3D. Here a landmark given as a pixel of a calibrated camera is lifted by casting the camera ray
through the pixel and taking the first hit on the mesh (open3d ``RaycastingScene``).

All functions are pure: arrays in, arrays out; file access is in :mod:`i3dmm.io`.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from i3dmm.contract import (
    ALL_LANDMARKS,
    EYE_CORNERS,
    MOUTH_CORNERS,
    NOSE_TIP,
    Camera,
    RawLandmarks,
    ScanError,
)

#: dlib 68-point indices of our 8 face landmarks, in ``FACE_LANDMARKS`` order
#: (right eye outer/inner, left eye inner/outer, nose tip, mouth right/left, chin).
DLIB68_TO_FACE: tuple[int, ...] = (36, 39, 42, 45, 30, 48, 54, 8)


@dataclass(frozen=True)
class LandmarkConfig:
    """Settings of landmark lifting/detection (config section ``landmarks``)."""

    #: Plausible range (mm) of the distance between the two outer eye corners (scale check).
    eye_span_mm: tuple[float, float] = (40.0, 160.0)
    #: Plausible range (mm) of the raw mesh's bounding-box diagonal (head with shoulders).
    mesh_size_mm: tuple[float, float] = (120.0, 2500.0)
    #: Face landmarks whose second singular value is below this fraction of the first
    #: (after centring) are rejected as collinear.
    collinear_tol: float = 0.05
    #: Image upsampling steps of dlib's face detector (detect mode only).
    detector_upsample: int = 1
    #: Ear landmarks farther than this (mm) from the mesh surface are refused (ours: a point
    #: picked on the scan lies on it; ears given in cm for a mesh in mm lie 10-30 mm off).
    max_ear_offset_mm: float = 5.0

    def check(self) -> None:
        for name in ("eye_span_mm", "mesh_size_mm"):
            lo, hi = getattr(self, name)
            if not 0 < lo < hi:
                raise ValueError(f"landmarks.{name} must be an increasing pair > 0")
        if not 0 < self.collinear_tol < 1:
            raise ValueError("landmarks.collinear_tol must be in (0, 1)")
        if self.detector_upsample < 0:
            raise ValueError("landmarks.detector_upsample must be >= 0")
        if not self.max_ear_offset_mm > 0:
            raise ValueError("landmarks.max_ear_offset_mm must be > 0")


def cast_rays(
    vertices: np.ndarray, faces: np.ndarray, origins: np.ndarray, directions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """First intersection of rays with a triangle mesh.

    vertices (V, 3), faces (F, 3) int, origins (N, 3), directions (N, 3) (need not be unit).
    Returns hit points (N, 3) (NaN where the ray misses) and a boolean hit mask (N,).
    """
    from i3dmm.geometry.open3d_import import open3d

    o3d = open3d()

    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    origins = np.asarray(origins, dtype=np.float64)
    directions = np.asarray(directions, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise ValueError(f"vertices must have shape (V, 3) with V > 0, got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"faces must have shape (F, 3) with F > 0, got {faces.shape}")
    if origins.shape != directions.shape or origins.ndim != 2 or origins.shape[1] != 3:
        raise ValueError("origins and directions must both have shape (N, 3)")
    # Ray cast in float32 around the mesh centre, to keep precision for far-off coordinates.
    centre = vertices.mean(axis=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor((vertices - centre).astype(np.float32)),
        o3d.core.Tensor(faces.astype(np.uint32)),
    )
    d = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    rays = np.concatenate([origins - centre, d], axis=1).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    t = ans["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t)
    points = np.full_like(origins, np.nan)
    points[hit] = origins[hit] + t[hit, None] * d[hit]
    return points, hit


def lift_pixels(
    scan: str, vertices: np.ndarray, faces: np.ndarray, camera: Camera, pixels: np.ndarray
) -> np.ndarray:
    """Lift (N, 2) pixels of ``camera`` to the first mesh hit, (N, 3) in mesh coordinates.

    Raises :class:`ScanError` naming the landmarks whose rays miss the mesh.
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    if pixels.ndim != 2 or pixels.shape[1] != 2:
        raise ValueError(f"pixels must have shape (N, 2), got {pixels.shape}")
    origins, dirs = camera.rays(pixels)
    points, hit = cast_rays(vertices, faces, origins, dirs)
    if not hit.all():
        names = [ALL_LANDMARKS[i] if len(pixels) == 8 else str(i) for i in np.flatnonzero(~hit)]
        raise ScanError(scan, f"camera rays of landmarks {names} miss the mesh")
    return points


def check_face_landmarks(scan: str, face_mm: np.ndarray, cfg: LandmarkConfig) -> None:
    """Validate (8, 3) face landmarks in mm: finite, not collinear, head-sized."""
    face_mm = np.asarray(face_mm, dtype=np.float64)
    if face_mm.shape != (8, 3):
        raise ScanError(scan, f"need 8 face landmarks (8, 3), got shape {face_mm.shape}")
    if not np.all(np.isfinite(face_mm)):
        raise ScanError(scan, "face landmarks contain NaN or infinite values")
    sv = np.linalg.svd(face_mm - face_mm.mean(axis=0), compute_uv=False)
    if sv[0] <= 0 or sv[1] < cfg.collinear_tol * sv[0]:
        raise ScanError(scan, "face landmarks are collinear (or coincide)")
    span = float(np.linalg.norm(face_mm[EYE_CORNERS[0]] - face_mm[EYE_CORNERS[3]]))
    lo, hi = cfg.eye_span_mm
    if not lo <= span <= hi:
        raise ScanError(
            scan,
            f"outer eye corners are {span:.1f} mm apart, outside [{lo}, {hi}] mm: "
            "wrong 'units' or not a head",
        )


def face_handedness(face: np.ndarray, toward_viewer: np.ndarray | None = None, min_nose=2.0):
    """Signs of the face landmarks' left/right order: (eyes, mouth), or None if undecidable.

    ``face`` (8, 3) in contract order (mm unless ``toward_viewer`` is given). For each of the
    eye axis (right outer -> left outer corner) and the mouth axis (right -> left corner), the
    triple product ``det[axis, up, forward]`` of unit vectors, with ``up`` from the mouth to
    the eyes and ``forward`` the face direction: ``toward_viewer`` (3,) (the camera that saw
    the face) or else the normal of the eye/mouth corners' plane on the nose tip's side.
    In a right-handed frame with x the subject's left, y up and z forward (the model frame)
    both are near +1; a mirrored order (or a mirror-image mesh) makes them negative. Returns
    None when there is no camera and the nose tip is within ``min_nose`` of that plane.
    """
    face = np.asarray(face, dtype=np.float64)
    corners = face[[*EYE_CORNERS, *MOUTH_CORNERS]]
    up = corners[:4].mean(axis=0) - corners[4:].mean(axis=0)
    if toward_viewer is None:
        centre = corners.mean(axis=0)
        normal = np.linalg.svd(corners - centre)[2][2]
        nose = float((face[NOSE_TIP] - centre) @ normal)
        if abs(nose) < min_nose:
            return None
        forward = normal * np.sign(nose)
    else:
        forward = np.asarray(toward_viewer, dtype=np.float64)

    def sign(axis):
        vecs = [v / max(np.linalg.norm(v), 1e-12) for v in (axis, up, forward)]
        return float(np.linalg.det(np.stack(vecs)))

    eye, mouth = (
        face[EYE_CORNERS[3]] - face[EYE_CORNERS[0]],
        face[MOUTH_CORNERS[1]] - face[MOUTH_CORNERS[0]],
    )
    return sign(eye), sign(mouth)


def check_handedness(scan: str, face: np.ndarray, toward_viewer: np.ndarray | None = None):
    """Raise :class:`ScanError` if the face landmarks' left/right order looks mirrored
    (:func:`face_handedness`)."""
    if toward_viewer is not None:
        check_camera_faces(scan, face, toward_viewer)
    signs = face_handedness(face, toward_viewer)
    if signs is None:
        return
    flipped = [part for part, s in zip(("eye", "mouth"), signs, strict=True) if s < 0]
    if flipped:
        back = (
            "; or the camera sees the back of the head: 2D landmarks lifted along its rays "
            f"land there (their nose tip stands {nose_relief(face)[0]:.0f} mm out of the "
            "corners' plane)"
            if toward_viewer is not None
            else ""
        )
        raise ScanError(
            scan,
            f"face landmark order looks mirrored ({' and '.join(flipped)} corners: the "
            "subject's left and right swapped): the order is right eye outer, right eye "
            "inner, left eye inner, left eye outer, nose tip, mouth right, mouth left, chin, "
            f"left/right of the subject (or the mesh is a mirror image{back})",
        )


def nose_relief(face: np.ndarray) -> tuple[float, np.ndarray]:
    """How far (mm) the nose tip of (8, 3) face landmarks stands out of the plane of the eye
    and mouth corners, and that plane's unit normal (3,) on the nose's side."""
    face = np.asarray(face, dtype=np.float64)
    corners = face[[*EYE_CORNERS, *MOUTH_CORNERS]]
    centre = corners.mean(axis=0)
    normal = np.linalg.svd(corners - centre)[2][2]
    nose = float((face[NOSE_TIP] - centre) @ normal)
    return abs(nose), normal * (np.sign(nose) or 1.0)


def check_camera_faces(
    scan: str, face: np.ndarray, toward_viewer: np.ndarray, min_nose: float = 2.0
) -> None:
    """Raise :class:`ScanError` when the camera that saw the face (``toward_viewer`` (3,), face
    -> camera centre) sits behind it: the nose tip of ``face`` (8, 3) mm points away from the
    camera. Such a camera makes every left/right order look mirrored, so it is told first."""
    relief, forward = nose_relief(face)
    toward = np.asarray(toward_viewer, dtype=np.float64)
    if relief < min_nose or float(forward @ toward) >= 0:
        return
    angle = np.degrees(np.arccos(np.clip(forward @ toward / np.linalg.norm(toward), -1, 1)))
    raise ScanError(
        scan,
        f"the camera faces away from the face: it sits behind the face landmarks ({angle:.0f} "
        "deg from the direction the nose points), so it sees the back of the head; check "
        "camera.R and camera.t (OpenCV convention: x_cam = R x + t, the camera looks along +z)",
    )


def check_ears_on_surface(
    scan: str,
    vertices: np.ndarray,
    faces: np.ndarray,
    ears: np.ndarray,
    mm_per_unit: float,
    cfg: LandmarkConfig,
) -> None:
    """Raise :class:`ScanError` naming the ear landmark farthest from the mesh surface when it
    lies more than ``cfg.max_ear_offset_mm`` off it. vertices (V, 3), faces (F, 3), ears (8, 3)
    in mesh units (NaN rows: covered ears)."""
    from i3dmm.geometry.surface import query_surface

    seen = np.flatnonzero(np.isfinite(ears).all(axis=1))
    if len(seen) == 0 or len(faces) == 0:
        return
    q = query_surface(vertices, faces, ears[seen], sign_rays=1)
    off = np.abs(q.sdf) * mm_per_unit
    worst = int(np.argmax(off))
    if off[worst] > cfg.max_ear_offset_mm:
        name = ALL_LANDMARKS[8 + int(seen[worst])]
        n_off = int((off > cfg.max_ear_offset_mm).sum())
        raise ScanError(
            scan,
            f"ear landmark {name} lies {off[worst]:.1f} mm from the mesh surface (more than "
            f"landmarks.max_ear_offset_mm = {cfg.max_ear_offset_mm:g}; {n_off} of {len(seen)} "
            "ear points off it): ears_3d must be points on the mesh, in its 'units'",
        )


def check_mesh_size(scan: str, vertices: np.ndarray, mm_per_unit: float, cfg: LandmarkConfig):
    """Raise :class:`ScanError` unless the mesh's bounding-box diagonal is head-sized."""
    ext = np.ptp(np.asarray(vertices, dtype=np.float64), axis=0)
    diag = float(np.linalg.norm(ext)) * mm_per_unit
    lo, hi = cfg.mesh_size_mm
    if not lo <= diag <= hi:
        raise ScanError(
            scan,
            f"mesh bounding-box diagonal is {diag:.1f} mm, outside [{lo}, {hi}] mm: "
            "wrong 'units' or not a head-sized object",
        )


def lift_landmarks(
    scan: str,
    vertices: np.ndarray,
    faces: np.ndarray,
    raw: RawLandmarks,
    cfg: LandmarkConfig,
    detected_2d: np.ndarray | None = None,
) -> np.ndarray:
    """All 16 landmarks of a scan in raw mesh coordinates converted to millimetres.

    vertices (V, 3) and faces (F, 3) of the raw mesh (mesh units); ``raw`` the parsed landmarks
    JSON; ``detected_2d`` (8, 2) pixels from :func:`detect_face_2d` when ``raw`` has neither
    ``face_3d`` nor ``face_2d``. Returns (16, 3) float64 mm, NaN rows for covered ears.
    Raises :class:`ScanError` for misses, collinear/degenerate landmarks or a scale mismatch.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise ScanError(scan, "mesh has no vertices")
    s = raw.mm_per_unit
    check_mesh_size(scan, vertices, s, cfg)
    if raw.face_3d is not None:
        face = raw.face_3d
    else:
        pixels = raw.face_2d if raw.face_2d is not None else detected_2d
        if pixels is None:
            raise ScanError(scan, "no face_3d/face_2d given and no detected landmarks passed")
        if raw.camera is None:
            raise ScanError(scan, "lifting 2D landmarks needs a 'camera'")
        face = lift_pixels(scan, vertices, faces, raw.camera, pixels)
    face_mm = np.asarray(face, dtype=np.float64) * s
    check_face_landmarks(scan, face_mm, cfg)
    toward = None if raw.camera is None else raw.camera.center() - np.mean(face, axis=0)
    check_handedness(scan, face_mm, toward)
    check_ears_on_surface(scan, vertices, faces, raw.ears_3d, s, cfg)
    return np.concatenate([face_mm, raw.ears_3d * s])


def _dlib_model_path() -> Path:
    """Path of dlib's 68-point predictor shipped by ``face-recognition-models``.

    Located with ``find_spec`` because importing the package needs ``pkg_resources``.
    """
    spec = importlib.util.find_spec("face_recognition_models")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(
            "face landmark detection needs the 'detect' extra: pip install '.[detect]'"
        )
    root = Path(next(iter(spec.submodule_search_locations)))
    path = root / "models" / "shape_predictor_68_face_landmarks.dat"
    if not path.exists():
        raise ImportError(f"dlib model {str(path)!r} is missing")
    return path


def detect_face_2d(scan: str, image: np.ndarray, upsample: int = 1) -> np.ndarray:
    """Detect the 8 face landmarks of our order on an (H, W, 3) uint8 front image.

    Uses dlib's frontal face detector and 68-point shape predictor (the largest face wins).
    Returns (8, 2) float64 pixels (x right, y down). Raises :class:`ScanError` when no face is
    found and ``ImportError`` when dlib / its model are not installed.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    try:
        import dlib
    except ImportError as exc:
        raise ImportError(
            "face landmark detection needs the 'detect' extra: pip install '.[detect]'"
        ) from exc
    model = _dlib_model_path()
    detector = dlib.get_frontal_face_detector()
    predictor = dlib.shape_predictor(str(model))
    img = np.ascontiguousarray(image)
    rects = detector(img, upsample)
    if len(rects) == 0:
        raise ScanError(scan, "no face found in the front image")
    rect = max(rects, key=lambda r: r.width() * r.height())
    shape = predictor(img, rect)
    pts = np.array([[shape.part(i).x, shape.part(i).y] for i in range(68)], dtype=np.float64)
    return pts[list(DLIB68_TO_FACE)]
