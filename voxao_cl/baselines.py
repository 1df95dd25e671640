"""Screen-space AO baselines over the same G-buffer: Crytek-style SSAO and GTAO (cl/baselines.cl).

Both estimate the project's AO definition (cosine-weighted visibility of the hemisphere
around the G-buffer normal, occluders counted within the AO radius R, world units) from the
visible layer only, so their errors are comparable with the voxel AO and the ray-traced
reference. They miss what the screen does not hold: off-screen geometry and surfaces hidden
behind the first hit (the depth buffer is read as a height field).

    gb = render_gbuffer(mesh, camera)
    v1 = ssao(gb, radius).visibility      # (H, W) float32 in [0, 1], NaN on background
    v2 = gtao(gb, radius).visibility

One class per method owns its kernel (:class:`SSAO`, :class:`GTAO`); the functions build one
and run it once. Results are :class:`voxao_cl.results.AOResult` with ``stats['ao_ms']`` the
kernel time (OpenCL profiling event) and the settings.
"""
from __future__ import annotations

import numpy as np

from .errors import VoxaoError
from .runtime import event_ms, get_runtime
from .results import AOResult

try:
    import pyopencl as cl
    import pyopencl.array as cla
except Exception:  # pragma: no cover - reported by runtime.get_runtime
    cl = None

KERNEL_FILE = 'baselines.cl'
LOCAL = (8, 8)
# 4x4 Bayer (ordered-dither) matrix: every 2x2 and 4x4 block covers the range evenly.
BAYER4 = np.array([[0, 8, 2, 10], [12, 4, 14, 6], [3, 11, 1, 9], [15, 7, 13, 5]], np.float64)


def view_space(gbuffer):
    """View-space inputs of the baseline kernels from a :class:`~voxao_cl.gbuffer.GBuffer`.

    Returns ``(pos4, nrm4, focal_px)``: ``pos4`` (H, W, 4) float32, xyz = (right, up, forward)
    coordinates relative to the eye in world units, w = 1 on foreground and 0 on background
    (xyz 0 there); ``nrm4`` (H, W, 4) float32 unit normals in the same frame, facing the
    camera (estimated from the positions when the G-buffer has none); ``focal_px`` =
    fy of :meth:`~voxao_cl.camera.Camera.pixel_mapping` (H / (2 tan(fov/2)) for the default
    mapping); the kernels take the whole mapping (:func:`projection`).
    """
    cam = gbuffer.camera
    r, u, f = cam.basis()
    rot = np.stack([r, u, f])                       # world -> view, rows
    mask = np.asarray(gbuffer.mask, bool)
    rel = np.asarray(gbuffer.pos_world, np.float64) - cam.eye
    pos = np.zeros(mask.shape + (4,), np.float32)
    pos[mask, :3] = rel[mask] @ rot.T
    pos[mask, 3] = 1.0
    normals = gbuffer.normal_world
    if normals is None:
        from .unproject import normals_from_positions
        normals = normals_from_positions(gbuffer.pos_world, cam.ray_origins())
    nrm_w = np.asarray(normals, np.float64)
    bad = mask & ~np.isfinite(nrm_w).all(-1)
    nrm_w = np.where(bad[..., None], -cam.ray_directions(), nrm_w)   # no normal: face the eye
    nrm = np.zeros(mask.shape + (4,), np.float32)
    nrm[mask, :3] = nrm_w[mask] @ rot.T
    return pos, nrm, float(cam.pixel_mapping()[1])


def projection(camera):
    """The kernels' projection arguments: (fx, fy, cx, cy) float32 (4,) and ortho int32."""
    return (np.asarray(camera.pixel_mapping(), np.float32),
            np.int32(1 if camera.orthographic else 0))


def _check_radius(radius):
    try:
        r = float(radius)
    except (TypeError, ValueError):
        raise VoxaoError(f'AO radius must be a positive number, got {radius!r}') from None
    if not (np.isfinite(r) and r > 0):
        raise VoxaoError(f'AO radius must be a positive number, got {radius!r}')
    return r


class _ScreenSpaceAO:
    """Shared plumbing: G-buffer upload, launch over (W, H) padded to the local size, result."""

    method = ''
    kernel_name = ''

    @classmethod
    def for_scene(cls, inputs, settings, **options) -> 'ScreenSpaceEstimator':
        """This method as a scene's estimator (see :mod:`voxao_cl.estimators`)."""
        return ScreenSpaceEstimator(cls(runtime=inputs.runtime, **options), settings,
                                    inputs.volume)

    def __init__(self, runtime=None):
        self.runtime = get_runtime(runtime)
        self.kernel = self.runtime.kernel(KERNEL_FILE, self.kernel_name,
                                          **self.defines())
        self.local = self.runtime.local_shape(LOCAL, self.kernel)
        self._tables = None

    def defines(self) -> dict:
        raise NotImplementedError

    def settings(self) -> dict:
        raise NotImplementedError

    def tables(self):
        """Device buffers of the method's constant tables (built once)."""
        raise NotImplementedError

    def extra_args(self, radius):
        raise NotImplementedError

    def run(self, gbuffer, radius) -> AOResult:
        """Visibility (H, W) float32 in [0, 1] (NaN on background) for AO radius ``radius``
        (world units) over ``gbuffer``."""
        radius = _check_radius(radius)
        cam = gbuffer.camera
        w, h = cam.width, cam.height
        pos, nrm, _ = view_space(gbuffer)
        # the view-space inputs are made on the host from the G-buffer's host arrays and
        # uploaded (counted copies, like every per-frame transfer)
        rt = self.runtime
        b_pos, b_nrm = rt.to_device(pos), rt.to_device(nrm)
        b_out = cla.empty(rt.queue, w * h, np.float32)
        ev = rt.launch(self.kernel, (w, h), self.local, b_pos.data, b_nrm.data, np.int32(w),
                       np.int32(h), *projection(cam), np.float32(radius),
                       *self.extra_args(radius), b_out.data)
        ms = event_ms(ev)
        vis = rt.to_host(b_out).reshape(h, w)
        stats = {'method': self.method, 'ao_ms': ms, 'radius_world': radius,
                 'pixels_shaded': int(np.count_nonzero(gbuffer.mask)),
                 'device': self.runtime.name, 'local_size': list(self.local),
                 **self.settings()}
        return AOResult(vis, cam, stats)

    __call__ = run


class ScreenSpaceEstimator:
    """A screen-space method as a :class:`voxao_cl.scene.Scene` estimator: it reads the
    frame's G-buffer only (no voxel grid), for AO radius ``settings.radius_world``.
    ``volume`` is the scene's gradient volume it was made for (unread; a scene refuses
    another scene's estimators)."""

    def __init__(self, method: _ScreenSpaceAO, settings, volume):
        self.method, self.settings, self.volume = method, settings, volume

    def shade(self, frame):
        """(H, W) float32 visibility and stats of a :class:`voxao_cl.estimators.Frame`."""
        result = self.method.run(frame.gbuffer, self.settings.radius_world)
        return result.visibility, result.stats


class SSAO(_ScreenSpaceAO):
    """Crytek-style SSAO (Mittring 2007), normal-oriented hemisphere variant.

    ``samples`` points per pixel in the hemisphere of radius R around the pixel's point; their
    directions are cosine-weighted (stratified) and their lengths in [0.1 R, R], denser near the
    centre (length fraction 0.1 + 0.9 t^length_power, t stratified; 2 is the classic choice),
    all drawn once from ``seed``. The kernel is rotated about the normal per pixel by a 4x4
    tiled angle (Bayer order). A sample counts as occluded when the visible surface on its eye
    ray (the tangent plane of the pixel it lands in) is more than ``bias`` x R in front of it
    and within R in depth of the receiver (range check); visibility = 1 - occluded fraction.
    Samples off screen or over background count as unoccluded.
    """

    method = 'ssao'
    kernel_name = 'voxao_ssao'

    def __init__(self, samples=16, seed=0, bias=0.0, length_power=2.0, runtime=None):
        samples = int(samples)
        if not 1 <= samples <= 1024:
            raise VoxaoError(f'SSAO samples must be between 1 and 1024, got {samples}')
        if not (np.isfinite(bias) and bias >= 0):
            raise VoxaoError(f'SSAO bias must be a non-negative fraction of R, got {bias!r}')
        if not (np.isfinite(length_power) and length_power >= 0):
            raise VoxaoError(f'SSAO length power must be >= 0, got {length_power!r}')
        self.samples, self.seed, self.bias = samples, int(seed), float(bias)
        self.length_power = float(length_power)
        super().__init__(runtime)

    def defines(self):
        return {'SSAO_SAMPLES': self.samples}

    def settings(self):
        return {'samples': self.samples, 'seed': self.seed, 'bias': self.bias,
                'length_power': self.length_power}

    @staticmethod
    def sample_kernel(samples, seed=0, length_power=2.0) -> np.ndarray:
        """(samples, 4) float32 offsets in the tangent frame (z = normal), units of R."""
        rng = np.random.default_rng(seed)
        n = samples
        u1 = (rng.permutation(n) + rng.random(n)) / n     # stratified cos^2(theta)
        u2 = (np.arange(n) + rng.random(n)) / n           # stratified azimuth
        rho = np.sqrt(u1)                                 # cosine-weighted: disk -> hemisphere
        phi = 2.0 * np.pi * u2
        dirs = np.stack([rho * np.cos(phi), rho * np.sin(phi), np.sqrt(1.0 - u1)], -1)
        t = (rng.permutation(n) + 0.5) / n
        scale = 0.1 + 0.9 * t ** length_power             # denser near the centre
        out = np.zeros((n, 4), np.float32)
        out[:, :3] = dirs * scale[:, None]
        return out

    @staticmethod
    def rotation_noise() -> np.ndarray:
        """(16,) float32 rotation angles (radians) of the 4x4 tile, row-major."""
        return ((BAYER4 + 0.5) / 16.0 * 2.0 * np.pi).astype(np.float32).ravel()

    def tables(self):
        if self._tables is None:
            ctx, mf = self.runtime.context, cl.mem_flags
            self._tables = (
                cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR,
                          hostbuf=self.sample_kernel(self.samples, self.seed,
                                                     self.length_power)),
                cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=self.rotation_noise()))
        return self._tables

    def extra_args(self, radius):
        return (np.float32(self.bias * radius),) + self.tables()


class GTAO(_ScreenSpaceAO):
    """GTAO (Jimenez et al. 2016) as structured in Intel's XeGTAO, without its denoiser.

    ``slices`` screen directions per pixel over [0, pi), rotated per pixel by a 4x4 tiled
    offset; ``steps`` horizon-search steps per side up to R projected at the pixel's depth,
    at ((k + jitter) / steps)^power of it (jitter also 4x4 tiled), first step at least 1.3
    pixels out; horizon cosines blended to the empty horizon over the last ``falloff`` x R
    (XeGTAO: 0.615; default 0 = hard cutoff at R, as the AO definition); the cosine-weighted visible arc of each slice
    integrated analytically about the projected normal; V = mean over slices.
    """

    method = 'gtao'
    kernel_name = 'voxao_gtao'

    def __init__(self, slices=4, steps=8, falloff=0.0, power=2.0, runtime=None):
        slices, steps = int(slices), int(steps)
        if not (1 <= slices <= 256 and 1 <= steps <= 256):
            raise VoxaoError(f'GTAO slices and steps must be between 1 and 256, got '
                             f'{slices}x{steps}')
        if not (0.0 <= falloff <= 1.0):
            raise VoxaoError(f'GTAO falloff must be a fraction of R in [0, 1], got {falloff!r}')
        if not (power > 0):
            raise VoxaoError(f'GTAO step power must be positive, got {power!r}')
        self.slices, self.steps = slices, steps
        self.falloff, self.power = float(falloff), float(power)
        super().__init__(runtime)

    def defines(self):
        return {'GTAO_SLICES': self.slices, 'GTAO_STEPS': self.steps,
                'GTAO_FALLOFF': self.falloff}

    def settings(self):
        return {'slices': self.slices, 'steps': self.steps, 'falloff': self.falloff,
                'power': self.power}

    @staticmethod
    def noise() -> np.ndarray:
        """(16, 2) float64 per tile position (row-major 4x4): (slice rotation, step jitter),
        both in [0, 1) and stratified over the tile (Bayer order, two different orderings)."""
        rot = (BAYER4 + 0.5) / 16.0
        jit = (BAYER4.T[::-1] + 0.5) / 16.0     # another ordering, decorrelated from rot
        return np.stack([rot.ravel(), jit.ravel()], -1)

    @staticmethod
    def step_fractions(steps, power=2.0) -> np.ndarray:
        """(16, steps) float32: step k of tile position t at ((k + jitter_t) / steps)^power of
        the projected radius (before the 1.3-pixel minimum is added)."""
        jit = GTAO.noise()[:, 1]
        k = np.arange(steps)
        return (((k[None, :] + jit[:, None]) / steps) ** power).astype(np.float32)

    def tables(self):
        if self._tables is None:
            ctx, mf = self.runtime.context, cl.mem_flags
            self._tables = tuple(
                cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
                for a in (self.noise()[:, 0].astype(np.float32),
                          self.step_fractions(self.steps, self.power)))
        return self._tables

    def extra_args(self, radius):
        return self.tables()


def ssao(gbuffer, radius, samples=16, runtime=None, seed=0, bias=0.0,
         length_power=2.0) -> AOResult:
    """Crytek-style SSAO of ``gbuffer`` for AO radius ``radius`` (world units).

    Returns an :class:`~voxao_cl.results.AOResult`: ``visibility`` (H, W) float32 in [0, 1],
    NaN on background; ``stats['ao_ms']`` the kernel time and the settings. See :class:`SSAO`.
    """
    return SSAO(samples=samples, seed=seed, bias=bias, length_power=length_power,
                runtime=runtime).run(gbuffer, radius)


def gtao(gbuffer, radius, slices=4, steps=8, runtime=None, falloff=0.0, power=2.0) -> AOResult:
    """GTAO of ``gbuffer`` for AO radius ``radius`` (world units); see :class:`GTAO`.

    Returns an :class:`~voxao_cl.results.AOResult` as :func:`ssao` does.
    """
    return GTAO(slices=slices, steps=steps, falloff=falloff, power=power,
                runtime=runtime).run(gbuffer, radius)
