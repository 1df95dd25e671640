"""The pinhole camera every stage shares (OpenGL lookAt, row 0 at the top).

Convention (mirrored by ``voxao_ray_dir`` in ``cl/common.h`` and checked by a test)::

    f = normalize(target - eye);  r = normalize(cross(f, up));  u = cross(r, f)
    sx = (2 (i + 0.5) / W - 1) tan(fov / 2) W / H
    sy = (1 - 2 (j + 0.5) / H) tan(fov / 2)
    dir = normalize(f + sx r + sy u)

for pixel column i and row j. All lengths are in the mesh's own world units.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
    """Pinhole camera. ``fov_deg`` is the vertical field of view; sizes are in pixels."""

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray = (0.0, 1.0, 0.0)
    fov_deg: float = 40.0
    width: int = 512
    height: int = 512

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

    # -- frame ---------------------------------------------------------------------------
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
        """Per-pixel (sx, sy) of the convention, shapes (W,) and (H,), float64."""
        i = np.arange(self.width) + 0.5
        j = np.arange(self.height) + 0.5
        sx = (2.0 * i / self.width - 1.0) * self.tan_half_fov * self.aspect
        sy = (1.0 - 2.0 * j / self.height) * self.tan_half_fov
        return sx, sy

    def ray_directions(self) -> np.ndarray:
        """Unit ray directions through the pixel centres, (H, W, 3) float64."""
        r, u, f = self.basis()
        sx, sy = self.screen_offsets()
        d = f[None, None, :] + sx[None, :, None] * r + sy[:, None, None] * u
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def kernel_frame(self):
        """(eye, right*tan*aspect, up*tan, forward) as float32 (4,) vectors for ``voxao_ray_dir``."""
        r, u, f = self.basis()
        t = self.tan_half_fov
        vecs = (self.eye, r * t * self.aspect, u * t, f)
        out = []
        for v in vecs:
            a = np.zeros(4, np.float32)
            a[:3] = v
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
        """OpenGL perspective projection (``gluPerspective``), (4, 4) float64."""
        check_near_far(near, far)
        t = 1.0 / self.tan_half_fov
        m = np.zeros((4, 4))
        m[0, 0] = t / self.aspect
        m[1, 1] = t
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
        return Camera(self.target + v_rot, self.target, self.up, self.fov_deg,
                      self.width, self.height)


def check_near_far(near, far):
    if not (np.isfinite(near) and np.isfinite(far) and 0.0 < near < far):
        raise VoxaoError(f'near and far planes must satisfy 0 < near < far, got {near}, {far}')


# -- depth conventions (mirrored by cl/unproject.cl) ----------------------------------------
DEPTH_KINDS = ('distance', 'window', 'reverse', 'linear')


def view_z_from_depth(depth, kind: str, near: float = None, far: float = None) -> np.ndarray:
    """Eye-space depth z (distance along ``forward``) from a depth buffer, float64.

    ``window``: OpenGL window depth in [0, 1] (glDepthRange 0..1);
    ``reverse``: reverse-Z, depth = near (far - z) / (z (far - near)) (far may be inf);
    ``linear``: z itself. (``distance`` is measured along each pixel's ray, not along
    ``forward``; :func:`voxao_cl.gbuffer.gbuffer_from_depth` handles it.) Non-finite depths
    stay non-finite.
    """
    d = np.asarray(depth, np.float64)
    if kind == 'linear':
        return d.copy()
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


def depth_from_view_z(z, kind: str, near: float = None, far: float = None) -> np.ndarray:
    """Inverse of :func:`view_z_from_depth`."""
    z = np.asarray(z, np.float64)
    if kind == 'linear':
        return z.copy()
    with np.errstate(divide='ignore', invalid='ignore'):
        if kind == 'window':
            ndc = ((far + near) - 2.0 * far * near / z) / (far - near)
            return 0.5 * ndc + 0.5
        if kind == 'reverse':
            if np.isinf(far):
                return near / z
            return near * (far - z) / (z * (far - near))
    raise VoxaoError(f'unknown depth kind {kind!r}; use one of {", ".join(DEPTH_KINDS)}')
