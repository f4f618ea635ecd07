"""The compiled segment loop over Embree's ``rtcOccluded1`` (numba, GIL-free, cached on disk).

Imported by :mod:`twin.radio.embree_direct` once the library is found; see there for the
segment convention. The function's address is an argument (``fn``), called through a small
intrinsic, so nothing process-specific is compiled in and the loop is cached like any other.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

from twin.jit import compiled


@intrinsic
def _call3(typingctx, fn, a, b):  # noqa: ANN001, ANN202 - numba's intrinsic protocol
    """Call the C function at address ``fn`` as ``void f(void *a, void *b, void *NULL)``."""
    if not all(isinstance(t, types.Integer) for t in (fn, a, b)):
        return None
    sig = types.void(fn, a, b)

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [p, p, p])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], p), builder.inttoptr(args[2], p), ir.Constant(p, None)])
        return context.get_dummy_value()

    return sig, codegen


@compiled
def trace_segments(fn: int, scene: int, points: np.ndarray, uavs: np.ndarray, origin: np.ndarray, eps: float,
                   x0: float, y0: float, ig: float, nx: int, ny: int, zlo: float, top: np.ndarray,
                   samples: np.ndarray, out: np.ndarray) -> int:
    """Clear flags of segments points[i] -> uavs[i] ((n, 3) float64, world frame [m]; uavs may be
    a single (1, 3) row for all) into ``out`` (n,) bool, tracing with ``rtcOccluded1`` at address
    ``fn`` in ``scene``; returns how many were proven blocked by a solid-column sample (the grid
    x0, y0, ig, nx, ny, zlo, top; nx = 0 or no samples: no culling)."""
    buf = np.zeros(24, np.float32)
    off = ((16 - buf.ctypes.data % 16) % 16) // 4  # RTCRay is 16-byte aligned
    ray = buf[off:off + 12]
    ray_u = ray.view(np.uint32)
    ptr = ray.ctypes.data
    culled = 0
    one = uavs.shape[0] == 1
    for i in range(points.shape[0]):
        j = 0 if one else i
        px, py, pz = points[i, 0] - origin[0], points[i, 1] - origin[1], points[i, 2] - origin[2]
        dx, dy, dz = uavs[j, 0] - points[i, 0], uavs[j, 1] - points[i, 1], uavs[j, 2] - points[i, 2]
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        if length <= eps:  # a zero-length segment is clear
            out[i] = True
            continue
        tnear = eps / length
        blocked = False
        for k in range(samples.shape[0]):  # a sample in a solid column: blocked for certain
            s = samples[k]
            if s < tnear:
                continue
            z = pz + dz * s
            if z <= zlo:
                continue
            cx = min(max((px + dx * s - x0) * ig, 0.0), nx - 1.0)
            cy = min(max((py + dy * s - y0) * ig, 0.0), ny - 1.0)
            if z < top[int(cx) * ny + int(cy)]:
                blocked = True
                break
        if blocked:
            out[i] = False
            culled += 1
            continue
        ray[0], ray[1], ray[2], ray[3] = px, py, pz, tnear
        ray[4], ray[5], ray[6], ray[7] = dx, dy, dz, 0.0
        ray[8] = 1.0
        ray_u[9], ray_u[10], ray_u[11] = 0xFFFFFFFF, 0, 0
        _call3(fn, scene, ptr)
        out[i] = ray[8] >= 0.0  # Embree sets tfar to -inf on a hit
    return culled
