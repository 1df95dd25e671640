"""The camera every stage shares (OpenGL lookAt, row 0 at the top): pinhole or orthographic.

Convention (mirrored by ``voxao_ray_dir``/``voxao_ray_origin`` in ``cl/common.h`` and checked
by tests), for pixel column i and row j::

    f = normalize(target - eye);  r = normalize(cross(f, up));  u = cross(r, f)
    x = ((i + 0.5) - cx) / fx,  y = (cy - (j + 0.5)) / fy        # the pixel mapping
    perspective:   origin = eye,              dir = normalize(f + x r + y u)
    orthographic:  origin = eye + x r + y u,  dir = f

``(fx, fy, cx, cy)`` (:meth:`Camera.pixel_mapping`) are in pixels, with the principal point
(cx, cy) a continuous pixel coordinate (pixel centres at i + 0.5, row 0 at the top). By default
fx = fy = H / (2 tan(fov/2)) and (cx, cy) = (W/2, H/2), which is the project's original
convention sx = (2 (i + 0.5) / W - 1) tan(fov/2) W/H, sy = (1 - 2 (j + 0.5) / H) tan(fov/2).
``intrinsics`` override them (off-centre principal points, fx != fy). An orthographic camera
(``ortho_height`` set: the world height of the view) has fx = fy = H / ortho_height pixels
per world unit unless ``intrinsics`` say otherwise; its depth is measured along f from the
plane through ``eye``. All lengths are in the mesh's own world units. The constructors
:meth:`Camera.from_view_projection`, :meth:`Camera.from_opencv`, :meth:`Camera.from_pose`,
:meth:`Camera.from_trimesh` and :meth:`Camera.orthographic_view` translate other conventions.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from . import constants
from .errors import VoxaoError

MAX_PIXELS = 16384 * 16384


def _vec3(value, name) -> np.ndarray:
    if np.iscomplexobj(value):
        raise VoxaoError(f'camera {name} must be three real numbers, got {value!r}')
    try:
        v = np.asarray(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise VoxaoError(f'camera {name} must be three numbers, got {value!r}') from None
    if not np.all(np.isfinite(v)):
        raise VoxaoError(f'camera {name} must be finite, got {v.tolist()}')
    return v


@dataclass(frozen=True)
class Camera:
    """Pinhole or orthographic camera. ``fov_deg`` is the vertical field of view (derived from
    ``intrinsics`` when they are given; unused by an orthographic camera); sizes in pixels.

    ``intrinsics``: optional (fx, fy, cx, cy) of the pixel mapping above, pixels (per unit of
    tangent for a pinhole, per world unit for an orthographic camera). ``ortho_height``: the
    world height of an orthographic view; None = perspective.
    """

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray = (0.0, 1.0, 0.0)
    fov_deg: float = 40.0
    width: int = 512
    height: int = 512
    intrinsics: tuple = None
    ortho_height: float = None

    def __post_init__(self):
        object.__setattr__(self, 'eye', _vec3(self.eye, 'eye'))
        object.__setattr__(self, 'target', _vec3(self.target, 'target'))
        object.__setattr__(self, 'up', _vec3(self.up, 'up'))
        try:
            fov = float(self.fov_deg)
            width, height = int(self.width), int(self.height)
        except (TypeError, ValueError):
            raise VoxaoError('camera fov, width and height must be numbers') from None
        if not (0.0 < fov < 180.0):
            raise VoxaoError(f'field of view must be between 0 and 180 degrees, got {fov}')
        if width <= 0 or height <= 0 or width != self.width or height != self.height:
            raise VoxaoError(f'image size must be positive integers, got {self.width}x{self.height}')
        if width * height > MAX_PIXELS:
            raise VoxaoError(f'image size {width}x{height} is too large '
                             f'(at most {MAX_PIXELS} pixels); choose a smaller --size')
        object.__setattr__(self, 'fov_deg', fov)
        object.__setattr__(self, 'width', width)
        object.__setattr__(self, 'height', height)
        self._check_mapping()
        view = self.target - self.eye
        scale = max(np.abs(self.eye).max(), np.abs(self.target).max(), 1e-300)
        if scale > 1e150:  # squared lengths would overflow float64
            raise VoxaoError(f'camera eye {self.eye.tolist()} or target {self.target.tolist()} '
                             'is too far from the origin; place the camera near the mesh')
        if np.linalg.norm(view) <= 1e-12 * scale:
            raise VoxaoError('camera eye and target coincide; move the eye away from the target')
        f = view / np.linalg.norm(view)
        up_norm = np.linalg.norm(self.up)
        if up_norm == 0 or np.linalg.norm(np.cross(f, self.up / up_norm)) < 1e-6:
            raise VoxaoError('camera up vector is zero or parallel to the view direction; '
                             'pick another --up')

    def _check_mapping(self):
        """Validate ``intrinsics``/``ortho_height`` and keep ``fov_deg`` consistent with them."""
        if self.intrinsics is not None:
            try:
                k = tuple(float(v) for v in np.asarray(self.intrinsics, np.float64).reshape(4))
            except (TypeError, ValueError):
                raise VoxaoError(f'camera intrinsics must be four numbers fx, fy, cx, cy, got '
                                 f'{self.intrinsics!r}') from None
            if not (np.all(np.isfinite(k)) and k[0] > 0 and k[1] > 0):
                raise VoxaoError(f'camera intrinsics need finite fx, fy > 0, got {k}')
            object.__setattr__(self, 'intrinsics', k)
        if self.ortho_height is not None:
            try:
                h = (self.height / self.intrinsics[1] if self.intrinsics is not None
                     else float(self.ortho_height))
            except (TypeError, ValueError):
                h = np.nan
            if not (np.isfinite(h) and h > 0):
                raise VoxaoError(f'orthographic view height must be a positive number, got '
                                 f'{self.ortho_height!r}')
            object.__setattr__(self, 'ortho_height', h)
        elif self.intrinsics is not None:
            fov = float(np.degrees(2.0 * np.arctan(0.5 * self.height / self.intrinsics[1])))
            object.__setattr__(self, 'fov_deg', fov)

    # -- frame ---------------------------------------------------------------------------
    @property
    def orthographic(self) -> bool:
        return self.ortho_height is not None

    def pixel_mapping(self) -> tuple:
        """(fx, fy, cx, cy) float of the convention: pixels per unit of tangent (perspective)
        or per world unit (orthographic), principal point in continuous pixel coordinates."""
        if self.intrinsics is not None:
            return self.intrinsics
        if self.orthographic:
            fy = self.height / self.ortho_height
        else:
            fy = self.height / (2.0 * self.tan_half_fov)
        return (fy, fy, self.width / 2.0, self.height / 2.0)

    def basis(self):
        """(right, up, forward) unit vectors, each (3,) float64."""
        f = self.target - self.eye
        f = f / np.linalg.norm(f)
        r = np.cross(f, self.up)
        r = r / np.linalg.norm(r)
        u = np.cross(r, f)
        return r, u, f

    @property
    def aspect(self) -> float:
        return self.width / self.height

    @property
    def tan_half_fov(self) -> float:
        return float(np.tan(np.radians(self.fov_deg) / 2.0))

    def screen_offsets(self):
        """Per-pixel (x, y) of the pixel mapping, shapes (W,) and (H,), float64: tangents
        (perspective) or world offsets from the eye (orthographic) along right and up."""
        fx, fy, cx, cy = self.pixel_mapping()
        sx = (np.arange(self.width) + 0.5 - cx) / fx
        sy = (cy - (np.arange(self.height) + 0.5)) / fy
        return sx, sy

    def ray_directions(self) -> np.ndarray:
        """Unit ray directions through the pixel centres, (H, W, 3) float64."""
        r, u, f = self.basis()
        if self.orthographic:
            return np.broadcast_to(f, (self.height, self.width, 3)).copy()
        sx, sy = self.screen_offsets()
        d = f[None, None, :] + sx[None, :, None] * r + sy[:, None, None] * u
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def ray_origins(self) -> np.ndarray:
        """Ray origins of the pixel centres, (H, W, 3) float64: the eye for a pinhole camera,
        the pixel's point on the plane through the eye for an orthographic one."""
        if not self.orthographic:
            return np.broadcast_to(self.eye, (self.height, self.width, 3)).copy()
        r, u, _ = self.basis()
        sx, sy = self.screen_offsets()
        return self.eye + sx[None, :, None] * r + sy[:, None, None] * u

    def unproject(self, depth, kind='distance', near=None, far=None) -> np.ndarray:
        """World positions (H, W, 3) float64 of a depth image (kinds of :data:`DEPTH_KINDS`);
        non-finite where the depth is."""
        dirs = self.ray_directions()
        if kind == 'distance':
            t = np.asarray(depth, np.float64)
        else:
            _, _, f = self.basis()
            t = view_z_from_depth(depth, kind, near, far, self.orthographic) / (dirs @ f)
        return self.ray_origins() + t[..., None] * dirs

    def kernel_frame(self):
        """(eye, right_s, up_s, forward) float32 (4,) vectors for ``voxao_ray_dir`` and
        ``voxao_ray_origin`` (cl/common.h): right_s = (r / fx, cx), up_s = (u / fy, cy),
        forward = (f, 1 if orthographic else 0)."""
        r, u, f = self.basis()
        fx, fy, cx, cy = self.pixel_mapping()
        vecs = ((self.eye, 0.0), (r / fx, cx), (u / fy, cy),
                (f, 1.0 if self.orthographic else 0.0))
        out = []
        for v, w in vecs:
            a = np.zeros(4, np.float32)
            a[:3] = v
            a[3] = w
            out.append(a)
        return out

    # -- OpenGL matrices -----------------------------------------------------------------
    def view_matrix(self) -> np.ndarray:
        """World -> eye (OpenGL: camera looks down -z), (4, 4) float64."""
        r, u, f = self.basis()
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = r, u, -f
        m[:3, 3] = -m[:3, :3] @ self.eye
        return m

    def projection_matrix(self, near: float, far: float) -> np.ndarray:
        """OpenGL projection (clip z in [-1, 1]), (4, 4) float64: ``glFrustum`` (equal to
        ``gluPerspective`` for a centred principal point) or ``glOrtho``. NDC x = -1 / +1
        at the left / right image edge, y = -1 at the bottom edge."""
        check_near_far(near, far)
        fx, fy, cx, cy = self.pixel_mapping()
        w, h = self.width, self.height
        m = np.zeros((4, 4))
        m[0, 0] = 2.0 * fx / w
        m[1, 1] = 2.0 * fy / h
        if self.orthographic:
            m[0, 3] = 2.0 * cx / w - 1.0
            m[1, 3] = 1.0 - 2.0 * cy / h
            m[2, 2] = -2.0 / (far - near)
            m[2, 3] = -(far + near) / (far - near)
            m[3, 3] = 1.0
            return m
        m[0, 2] = 1.0 - 2.0 * cx / w
        m[1, 2] = 2.0 * cy / h - 1.0
        m[2, 2] = (far + near) / (near - far)
        m[2, 3] = 2.0 * far * near / (near - far)
        m[3, 2] = -1.0
        return m

    def near_far_for_bounds(self, bounds) -> tuple:
        """A near/far pair that encloses an axis-aligned box (2, 3), with some slack."""
        bounds = np.asarray(bounds, np.float64)
        corners = np.array([[bounds[a, 0], bounds[b, 1], bounds[c, 2]]
                            for a in (0, 1) for b in (0, 1) for c in (0, 1)])
        _, _, f = self.basis()
        z = (corners - self.eye) @ f
        diag = float(np.linalg.norm(bounds[1] - bounds[0])) or 1.0
        far = max(float(z.max()), 0.0) * 1.01 + 1e-3 * diag
        near = max(float(z.min()) * 0.99, far * 1e-4)
        return near, far

    @classmethod
    def default_for_bounds(cls, bounds, width=512, height=512, fov_deg=40.0,
                           eye=None, target=None, up=(0.0, 1.0, 0.0)):
        """The project's default view: target = box centre, eye along (0.3, 0.4, 1.0)
        at 1.5 box diagonals. Explicit ``eye``/``target`` override the defaults."""
        bounds = np.asarray(bounds, np.float64)
        centre = bounds.mean(axis=0)
        diag = float(np.linalg.norm(bounds[1] - bounds[0]))
        target = centre if target is None else target
        if eye is not None:
            return cls(eye=eye, target=target, up=up, fov_deg=fov_deg, width=width,
                       height=height)
        d = np.array([0.3, 0.4, 1.0])
        with np.errstate(over='ignore', invalid='ignore'):
            eye = np.asarray(target, np.float64) + d / np.linalg.norm(d) * 1.5 * diag
        try:
            return cls(eye=eye, target=target, up=up, fov_deg=fov_deg, width=width,
                       height=height)
        except VoxaoError as exc:
            if 'camera eye' not in str(exc):
                raise
            # the eye was not given: say what made the default one unusable
            raise VoxaoError(f'the default view cannot be placed for a mesh {diag:.3g} units '
                             f'across centred at {np.round(centre, 6).tolist()}; give --eye and '
                             '--target (Camera(eye, target, ...) in Python)') from None

    def orbit(self, angle_deg: float) -> 'Camera':
        """The same camera rotated about the target around the up axis."""
        a = np.radians(angle_deg)
        k = self.up / np.linalg.norm(self.up)
        v = self.eye - self.target
        v_rot = (v * np.cos(a) + np.cross(k, v) * np.sin(a) + k * (k @ v) * (1 - np.cos(a)))
        return dataclasses.replace(self, eye=self.target + v_rot)

    def resized(self, width: int, height: int) -> 'Camera':
        """The same view at another image size (intrinsics scaled with it)."""
        k = self.intrinsics
        if k is not None:
            sx, sy = width / self.width, height / self.height
            k = (k[0] * sx, k[1] * sy, k[2] * sx, k[3] * sy)
        return dataclasses.replace(self, width=width, height=height, intrinsics=k)

    # -- other conventions ---------------------------------------------------------------
    @classmethod
    def orthographic_view(cls, eye, target, up=(0.0, 1.0, 0.0), view_height=1.0,
                          width=512, height=512) -> 'Camera':
        """Orthographic camera looking from ``eye`` towards ``target``; ``view_height``: the
        world height the image covers (its width follows from the aspect ratio)."""
        return cls(eye, target, up, 40.0, width, height, ortho_height=view_height)

    @classmethod
    def from_view_projection(cls, view, proj, width, height) -> 'Camera':
        """From an OpenGL view matrix (world -> eye, camera looking down -z, y up; rigid,
        right-handed) and projection matrix (``glFrustum``/``gluPerspective`` with
        P[3] = (0, 0, -1, 0), or ``glOrtho`` with P[3] = (0, 0, 0, 1); no skew), both (4, 4),
        column vectors (``clip = P @ V @ (x, y, z, 1)``: transpose DirectX/row-major ones).
        NDC x = -1 at the left image edge, y = -1 at the bottom (window origin bottom-left);
        the depth row is not used here (:func:`near_far_from_projection` reads it)."""
        view = _matrix4(view, 'view matrix')
        proj = _matrix4(proj, 'projection matrix')
        rot = view[:3, :3]
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise VoxaoError('the view matrix is not a rotation plus translation (scaled or '
                             'mirrored); give the rigid world -> eye transform')
        if not np.allclose(view[3], [0, 0, 0, 1]):
            raise VoxaoError('the view matrix\'s last row must be 0, 0, 0, 1')
        r, u, back = rot
        eye = -rot.T @ view[:3, 3]
        w, h = int(width), int(height)
        kind = _projection_kind(proj)
        if kind == 'perspective':
            p = proj / -proj[3, 2]
            k = (0.5 * w * p[0, 0], 0.5 * h * p[1, 1], 0.5 * w * (1.0 - p[0, 2]),
                 0.5 * h * (1.0 + p[1, 2]))
        else:
            p = proj / proj[3, 3]
            k = (0.5 * w * p[0, 0], 0.5 * h * p[1, 1], 0.5 * w * (1.0 + p[0, 3]),
                 0.5 * h * (1.0 - p[1, 3]))
        if not (k[0] > 0 and k[1] > 0):
            raise VoxaoError('the projection mirrors the image (negative x or y scale); give '
                             'an OpenGL projection matrix')
        return cls(eye, eye - back, u, 40.0, w, h, intrinsics=k,
                   ortho_height=1.0 if kind == 'orthographic' else None)

    @classmethod
    def from_opencv(cls, K, R, t, width, height) -> 'Camera':
        """From an OpenCV pinhole: ``K`` (3, 3) intrinsics [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
        in pixels, ``R`` (3, 3) rotation and ``t`` (3,) translation of x_cam = R x_world + t
        (camera x right, y down, z forward). OpenCV puts pixel centres at integer coordinates,
        so cx, cy here are this convention's minus 0.5. Skew (K[0, 1]) is not supported."""
        K = np.asarray(K, np.float64)
        R = np.asarray(R, np.float64)
        t = np.asarray(t, np.float64).reshape(3)
        if K.shape != (3, 3) or R.shape != (3, 3):
            raise VoxaoError('OpenCV K and R must be 3x3 matrices')
        if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]) or not np.allclose(K[2], [0, 0, 1]) or K[1, 0]:
            raise VoxaoError('OpenCV K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)')
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise VoxaoError('OpenCV R must be a rotation matrix (orthonormal, det +1)')
        eye = -R.T @ t
        r, down, f = R
        k = (K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5)
        return cls(eye, eye + f, -down, 40.0, int(width), int(height), intrinsics=k)

    @classmethod
    def from_pose(cls, pose, fov_deg, width, height, ortho_height=None) -> 'Camera':
        """From a camera-to-world pose (4, 4) in the OpenGL/pyrender/trimesh convention:
        columns 0, 1, 2 are the camera's right, up and backward axes (it looks down its -z),
        column 3 its position. ``fov_deg``: vertical field of view in degrees (pyrender's
        ``yfov`` is in radians: pass ``np.degrees(yfov)``)."""
        pose = _matrix4(pose, 'camera pose')
        rot = pose[:3, :3]
        if not np.allclose(rot.T @ rot, np.eye(3), atol=1e-6) or np.linalg.det(rot) < 0:
            raise VoxaoError('the camera pose is not a rotation plus translation')
        eye = pose[:3, 3]
        return cls(eye, eye - rot[:, 2], rot[:, 1], fov_deg, int(width), int(height),
                   ortho_height=ortho_height)

    @classmethod
    def from_trimesh(cls, scene) -> 'Camera':
        """From a ``trimesh.Scene``'s camera: ``scene.camera_transform`` (the pose, as
        :meth:`from_pose`), ``scene.camera.resolution`` (W, H) and ``scene.camera.K``
        (fx, fy, cx, cy with pixel centres at i + 0.5, as trimesh's ``camera_rays``)."""
        cam = getattr(scene, 'camera', None)
        if cam is None or not hasattr(scene, 'camera_transform'):
            raise VoxaoError(f'not a trimesh.Scene with a camera: {type(scene).__name__}')
        w, h = (int(v) for v in cam.resolution)
        K = np.asarray(cam.K, np.float64)
        pose = np.asarray(scene.camera_transform, np.float64)
        base = cls.from_pose(pose, 40.0, w, h)
        return dataclasses.replace(base, intrinsics=(K[0, 0], K[1, 1], K[0, 2], K[1, 2]))


def _matrix4(m, what) -> np.ndarray:
    try:
        m = np.asarray(m, np.float64).reshape(4, 4)
    except (TypeError, ValueError):
        raise VoxaoError(f'the {what} must be 16 numbers (4x4), got {np.shape(m)}') from None
    if not np.all(np.isfinite(m)):
        raise VoxaoError(f'the {what} holds NaN or infinite values')
    return m


def _projection_kind(proj) -> str:
    p = np.asarray(proj, np.float64)
    scale = np.abs(p).max() or 1.0
    tol = 1e-9 * scale
    if max(abs(p[3, 0]), abs(p[3, 1]), abs(p[0, 1]), abs(p[1, 0]), abs(p[2, 0]),
           abs(p[2, 1])) > tol:
        raise VoxaoError('the projection matrix has skew or tilted z/w rows; give an OpenGL '
                         'perspective or orthographic projection (transpose a row-major one)')
    if p[3, 2] < -tol and abs(p[3, 3]) <= tol:
        return 'perspective'
    if abs(p[3, 2]) <= tol and p[3, 3] > tol:
        return 'orthographic'
    raise VoxaoError('the projection matrix is neither OpenGL perspective (last row 0, 0, -1, '
                     '0) nor orthographic (0, 0, 0, 1); transpose a row-major one')


def near_far_from_projection(proj) -> tuple:
    """(near, far) of an OpenGL projection matrix (clip z in [-1, 1]); far may be inf."""
    p = _matrix4(proj, 'projection matrix')
    if _projection_kind(p) == 'perspective':
        p = p / -p[3, 2]
        a, b = p[2, 2], p[2, 3]
        near = b / (a - 1.0)
        far = b / (a + 1.0) if a != -1.0 else np.inf
    else:
        p = p / p[3, 3]
        near = (p[2, 3] + 1.0) / p[2, 2]
        far = (p[2, 3] - 1.0) / p[2, 2]
    return float(near), float(far)


def check_near_far(near, far):
    if not (np.isfinite(near) and np.isfinite(far) and 0.0 < near < far):
        raise VoxaoError(f'near and far planes must satisfy 0 < near < far, got {near}, {far}')


# -- depth conventions (mirrored by cl/unproject.cl) ----------------------------------------
DEPTH_KINDS = constants.DEPTH_KINDS


def view_z_from_depth(depth, kind: str, near: float = None, far: float = None,
                      orthographic: bool = False) -> np.ndarray:
    """Eye-space depth z (distance along ``forward``) from a depth buffer, float64.

    ``window``: OpenGL window depth in [0, 1] (glDepthRange 0..1);
    ``reverse``: reverse-Z, depth = near (far - z) / (z (far - near)) (far may be inf);
    ``linear``: z itself. (``distance`` is measured along each pixel's ray, not along
    ``forward``; :func:`voxao_cl.gbuffer.gbuffer_from_depth` handles it.) Non-finite depths
    stay non-finite. ``orthographic``: depth is affine in z, window = (z - near) /
    (far - near) and reverse = 1 - window (far must be finite).
    """
    d = np.asarray(depth, np.float64)
    if kind == 'linear':
        return d.copy()
    if orthographic and kind in ('window', 'reverse'):
        check_near_far(near, far)
        return near + (d if kind == 'window' else 1.0 - d) * (far - near)
    check_near_far(near, far if np.isfinite(far) else near * 2)
    with np.errstate(divide='ignore', invalid='ignore'):
        if kind == 'window':
            ndc = 2.0 * d - 1.0
            return 2.0 * far * near / ((far + near) - ndc * (far - near))
        if kind == 'reverse':
            if np.isinf(far):
                return near / d
            return near * far / (d * (far - near) + near)
    raise VoxaoError(f'unknown depth kind {kind!r}; use one of {", ".join(DEPTH_KINDS)}')


def depth_from_view_z(z, kind: str, near: float = None, far: float = None,
                      orthographic: bool = False) -> np.ndarray:
    """Inverse of :func:`view_z_from_depth`."""
    z = np.asarray(z, np.float64)
    if kind == 'linear':
        return z.copy()
    if orthographic and kind in ('window', 'reverse'):
        window = (z - near) / (far - near)
        return window if kind == 'window' else 1.0 - window
    with np.errstate(divide='ignore', invalid='ignore'):
        if kind == 'window':
            ndc = ((far + near) - 2.0 * far * near / z) / (far - near)
            return 0.5 * ndc + 0.5
        if kind == 'reverse':
            if np.isinf(far):
                return near / z
            return near * (far - z) / (z * (far - near))
    raise VoxaoError(f'unknown depth kind {kind!r}; use one of {", ".join(DEPTH_KINDS)}')
