"""The checkerboard's plan on a device against its numpy reference, shared by
tests/test_device_gbuffer.py and the strict suite (tests/strict/test_strict.py)."""
import numpy as np

from voxao_cl.denoise import checker_plan_device, checker_traced, pixel_footprint
from voxao_cl.gbuffer import render_gbuffer


def plan_and_reference(runtime, bvh, cam):
    """(pixels, device plan, numpy plan, the device's count of traced receivers) for every
    foreground pixel of ``cam`` over ``bvh``: cl/denoise.cl voxao_checker_plan and
    voxao_cl.denoise.checker_traced, both with the denoise's 3 x 3 window."""
    gb = render_gbuffer(bvh, cam, runtime=runtime)
    pixels = np.flatnonzero(gb.mask.ravel()).astype(np.int32)
    receiver_at = np.full(cam.width * cam.height, -1, np.int32)
    receiver_at[pixels] = np.arange(len(pixels))
    traced, count, event = checker_plan_device(runtime, gb, runtime.to_device(pixels),
                                               len(pixels), runtime.to_device(receiver_at), 1)
    got = runtime.to_host(traced, len(pixels), wait_for=[event]).astype(bool)
    want = checker_traced(pixels, gb.pos_world, gb.facing_normals(),
                          pixel_footprint(cam, gb.pos_world), 1)
    return pixels, got, want, int(runtime.to_host(count)[0])
