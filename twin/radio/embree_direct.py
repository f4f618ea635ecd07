"""Embree's C API, called directly: a scene of the city mesh and a compiled segment loop that
releases the GIL.

embreex's ``run`` takes the GIL back for every ray, so Python threads over it trace no faster
than one. Here the scene is built through the C API of the very library embreex ships
(``libembree4``, loaded with ctypes), and the per-ray loop is compiled by numba with
``nogil=True`` (:mod:`twin.radio.embree_kernel`): each call traces a whole slice of segments in
machine code, so two threads trace on two cores, and the loop also builds each ray from the
float64 segment and culls the segments that a solid-column sample proves blocked (see
:class:`twin.radio.solid_grid.SolidGrid`), with no numpy temporaries.

Each segment is cast from the point towards the UAV, starting ``eps`` [m] from the point
(``tnear = eps / length``) and ending at the UAV (``tfar = 1``): the same segment that
:class:`twin.radio.embree.EmbreeLos` defines (clear of a surface the point lies on), traced from the
end where blockers are (a street canyon around the user), which finds them sooner.

:func:`load` returns None (with the reason) when the library or numba is missing; the engine then
falls back to embreex's own calls on one core.
"""

from __future__ import annotations

import ctypes
import glob
import os
import weakref
from typing import Any

import numpy as np

_RTC_GEOMETRY_TYPE_TRIANGLE = 0
_RTC_BUFFER_TYPE_INDEX = 0
_RTC_BUFFER_TYPE_VERTEX = 1
_RTC_FORMAT_UINT3 = 0x5003
_RTC_FORMAT_FLOAT3 = 0x9003
_RTC_BUILD_QUALITY_HIGH = 2


def _library_paths() -> list[str]:
    """Candidate paths of the Embree 4 library that the installed embreex wheel ships."""
    try:
        import embreex
    except ImportError:
        return []
    pkg = os.path.dirname(embreex.__file__)
    site = os.path.dirname(pkg)
    found: list[str] = []
    for pattern in ("embreex.libs/libembree4*.so*", "embreex/.dylibs/libembree4*.dylib",
                    "embreex/libembree4*", "embreex.libs/embree4*.dll", "embreex/embree4*.dll"):
        found += sorted(glob.glob(os.path.join(site, pattern)))
    return found


class _Api:
    """The few Embree 4 entry points this module calls, with their C signatures."""

    def __init__(self, path: str) -> None:
        lib = ctypes.CDLL(path)
        vp, u = ctypes.c_void_p, ctypes.c_uint
        sig = {
            "rtcNewDevice": (vp, [ctypes.c_char_p]),
            "rtcNewScene": (vp, [vp]),
            "rtcNewGeometry": (vp, [vp, ctypes.c_int]),
            "rtcSetNewGeometryBuffer": (vp, [vp, ctypes.c_int, u, ctypes.c_int, ctypes.c_size_t, ctypes.c_size_t]),
            "rtcCommitGeometry": (None, [vp]),
            "rtcAttachGeometry": (u, [vp, vp]),
            "rtcReleaseGeometry": (None, [vp]),
            "rtcSetSceneBuildQuality": (None, [vp, ctypes.c_int]),
            "rtcCommitScene": (None, [vp]),
            "rtcReleaseScene": (None, [vp]),
            "rtcReleaseDevice": (None, [vp]),
            "rtcGetDeviceError": (ctypes.c_int, [vp]),
        }
        for name, (res, args) in sig.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = res, args
            setattr(self, name, fn)
        # rtcOccluded1(RTCScene, RTCRay*, RTCOccludedArguments* = NULL): its address, which the
        # compiled loop calls (an argument, so the loop itself is cached on disk)
        self.occluded1 = int(ctypes.cast(lib.rtcOccluded1, vp).value)
        self.lib, self.path = lib, path


_API: _Api | None = None
_KERNEL: Any = None
_WHY: str | None = None


def load() -> tuple[Any, str | None]:
    """(the compiled segment kernel, None), or (None, why it is unavailable). Cached."""
    global _API, _KERNEL, _WHY
    if _KERNEL is not None or _WHY is not None:
        return _KERNEL, _WHY
    try:
        paths = _library_paths()
        if not paths:
            raise OSError("embreex ships no libembree4 library here")
        api = _Api(paths[0])
        from twin.radio.embree_kernel import trace_segments

        _API, _KERNEL = api, trace_segments
    except (ImportError, OSError, AttributeError) as exc:  # the engine says so, once per engine
        _WHY = f"direct Embree calls unavailable: {type(exc).__name__}: {exc}"
    return _KERNEL, _WHY


class DirectScene:
    """An Embree 4 scene of a triangle mesh built through the C API (high-quality BVH).

    Args:
        vertices32: (v, 3) float32 vertices in the engine's scene frame [m].
        faces32: (f, 3) int32 triangle indices (f >= 1).
    """

    def __init__(self, vertices32: np.ndarray, faces32: np.ndarray) -> None:
        kernel, why = load()
        if kernel is None:
            raise OSError(why)
        api = _API
        assert api is not None
        self.kernel = kernel
        self.occluded1 = api.occluded1
        device = api.rtcNewDevice(b"threads=1")
        if not device:
            raise OSError("rtcNewDevice failed")
        scene = api.rtcNewScene(device)
        api.rtcSetSceneBuildQuality(scene, _RTC_BUILD_QUALITY_HIGH)
        geom = api.rtcNewGeometry(device, _RTC_GEOMETRY_TYPE_TRIANGLE)
        v = np.ascontiguousarray(vertices32, dtype=np.float32)
        f = np.ascontiguousarray(faces32, dtype=np.uint32)
        vb = api.rtcSetNewGeometryBuffer(geom, _RTC_BUFFER_TYPE_VERTEX, 0, _RTC_FORMAT_FLOAT3, 12, len(v))
        ib = api.rtcSetNewGeometryBuffer(geom, _RTC_BUFFER_TYPE_INDEX, 0, _RTC_FORMAT_UINT3, 12, len(f))
        if not vb or not ib:
            err = api.rtcGetDeviceError(device)
            api.rtcReleaseGeometry(geom)
            api.rtcReleaseScene(scene)
            api.rtcReleaseDevice(device)
            raise OSError(f"rtcSetNewGeometryBuffer failed (device error {err})")
        ctypes.memmove(vb, v.ctypes.data, v.nbytes)
        ctypes.memmove(ib, f.ctypes.data, f.nbytes)
        api.rtcCommitGeometry(geom)
        api.rtcAttachGeometry(scene, geom)
        api.rtcReleaseGeometry(geom)
        api.rtcCommitScene(scene)
        err = api.rtcGetDeviceError(device)
        if err:
            api.rtcReleaseScene(scene)
            api.rtcReleaseDevice(device)
            raise OSError(f"Embree scene build failed (device error {err})")
        self.scene = int(scene)
        self._finalizer = weakref.finalize(self, DirectScene._release, api, scene, device)

    @staticmethod
    def _release(api: _Api, scene: int, device: int) -> None:
        api.rtcReleaseScene(scene)
        api.rtcReleaseDevice(device)

    def close(self) -> None:
        self._finalizer()
