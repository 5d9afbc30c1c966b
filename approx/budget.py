"""Memory budget of the fast path: bytes per radiance cache and per G-buffer sample, checked before allocating.

The renderer's memory is proportional to what the method needs: per cache its lumitexel hit records, their
neighbour pairs and its maps; per subpixel sample its G-buffer record and its splat pairs. This module
computes those byte counts *from the layout* (the array types the stages store, the texel counts of
:func:`approx.paraboloid.paraboloid_grid`, the level plan of :func:`approx.preconvolve.level_plan`, the
zone overlap of :mod:`approx.caches`) -- not from measurements -- and :func:`check_memory` compares the
estimate with the memory the system has available before the cold start allocates anything.
``tests/test_budget.py`` compares the estimate with the resident memory a cold start really grows by.

Layout (``N`` lumitexel size, ``M`` bounce size, ``T_N``/``T_M`` texels traced per map -- the texels of
the disk, ``paraboloid_grid(N).traced_count`` -- ``L`` lights, ``k`` record neighbours, ``S`` the final
pyramid's convolution input, Dr.Jit ``Float``/``UInt32`` 4 bytes, ``Bool`` 1 byte):

==========================  ================================  ==============================================
per cache                   bytes                             why
==========================  ================================  ==============================================
fine hit records (kept)     ``T_N (45 + 16 L)``               position 12, shading normal 12, object id 4,
                                                              valid 1, ``wo`` 12, footprint 4; per light
                                                              ``E V`` (12) and ``cos_r`` (4): what
                                                              re-shading reads (kd, ks, alpha are the
                                                              material table's, gathered when shading; a
                                                              textured scene stores them: 28 more)
fine records, while set up  ``T_N 12``                        the facing normal the footprints read, freed
                                                              before the pairs, slots and maps below exist,
                                                              so a cache needs the larger of the two, not
                                                              their sum (traced lean: geometric normal, UV,
                                                              distance and the untextured BRDF are never
                                                              stored, the light terms come out of the
                                                              tracing kernel)
bounce hit records          ``T_M 109``                       the full record (105) and footprint: the
                                                              iteration and the editor read them all
bounce pairs                ``T_M (28 k + 8)``                per pair query, cache, weight and four lookup
                                                              coordinates; per slot CSR start and order
  while grouped             ``T_M 28 k``                      the unsorted copy :class:`CachePairs.grouped`
                                                              gathers from
bounce slots                ``T_M 41 + 4 M^2``                the records' BRDF, footprint and ``n . wo`` in
                                                              slot order; the slot of every map texel
maps                        ``12 (2 N^2 + S^2 + 4 M^2)``      direct term (and the sum of one edit), its
                                                              convolution input, the indirect term (current,
                                                              previous, one-bounce zeros, last step)
pyramids                    ``12 sum_levels size^2``          the final pyramid and the iteration's (level
                                                              plans of both builders)
==========================  ================================  ==============================================

==========================  ================================  ==============================================
per subpixel sample         bytes                             why
==========================  ================================  ==============================================
G-buffer record             ``105 + 28 L``                    surface point (77), ``wo``, light samples
stage images                ``12 * 6``                        direct, indirect1, indirect, full, translucent,
                                                              one spare (Color3f each)
splat pairs                 ``P (28 + 40) + 5``               ``P = overlap^2 spacing_neighbours`` zones
                                                              cover a point (a zone's radius is ``overlap``
                                                              times the distance to the
                                                              ``spacing_neighbours``-th neighbour, so its
                                                              disk holds that many caches times
                                                              ``overlap^2``); 28 bytes a stored pair, 40 the
                                                              set-up copies (sample, cache, weight; float64
                                                              weight and int64 sample in NumPy for the
                                                              prune); coverage and fill flag
==========================  ================================  ==============================================

Fixed: the shadow maps (``faces R^2 4`` bytes per light), the raw-lane chunk of the splat pairs
(``2^22 x 13`` bytes), the query block of the records' neighbours (``min(2^18, queries) x 8 x 60`` bytes: k-d
tree indices and distances, weights and cosines in float64 and the Dr.Jit copies), and the numerical integration of the paraboloid grid
(``1024^2 x 40`` bytes of float64 temporaries, once per map size). Not counted: the interpreter, Mitsuba and
the compiled kernels (already resident when the check runs: :func:`available_bytes` is what remains),
translucent objects (:mod:`approx.translucent_gi`, scene-dependent).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from matedit.core.errors import UserError
from matedit.core.limits import SAFETY, available_bytes   # one home: the memory there is (re-exported here)

from .paraboloid import paraboloid_grid
from .preconvolve import iteration_plan, level_plan
from .settings import ApproxSettings
from .shadowmap import _faces_of    # the shadow maps' own rule for how many faces a light has

__all__ = ["MemoryEstimate", "bytes_per_cache", "bytes_per_sample", "fixed_bytes", "estimate", "estimate_bytes",
           "available_bytes", "check_memory", "check_film_memory", "SAFETY"]

#: Layout constants (bytes), see the module docstring's tables.
_FINE_KEPT = 45
_TEXTURED = 28
_PER_LIGHT_TERM = 16
_FINE_SETUP = 12
_RECORD = 105
_FOOTPRINT = 4
_PAIR = 28
_PAIR_SETUP = 40
_SLOT = 41
_LIGHT_SAMPLE = 28
_COLOR = 12
_STAGE_IMAGES = 6
_PAIR_CHUNK_BYTES = (1 << 22) * 13
_QUERY_BLOCK = 1 << 18
_QUERY_BLOCK_BYTES = 8 * 60              # per query: ``search`` = 8 candidates of 60 bytes
_GRID_TEMP_BYTES = 1024 * 1024 * 40


def _pyramid_texels(prc) -> int:
    """Texels per cache of the final and the iteration's pyramid (one channel)."""
    n, m = prc.lumitexel_size, min(prc.bounce_size, prc.lumitexel_size)
    final = level_plan(n, texels_per_sigma=prc.texels_per_sigma)
    s = min(l.size for l in final if l.raw)
    s_it = int(min(prc.iteration_input, s, m))
    it = iteration_plan(m, s_it)
    return sum(l.size ** 2 for l in final) + sum(l.size ** 2 for l in it), s


def bytes_per_cache(prc, n_lights: int, textured: bool = False) -> dict:
    """Bytes each radiance cache needs at the cold start's peak, by component (module docstring table).

    Parameters
    ----------
    prc : approx.settings.PRCSettings
    n_lights : int
    textured : bool
        Whether some object has a texture (the fine records then keep their BRDF parameters).

    Returns
    -------
    dict
        ``component -> bytes``.
    """
    n, m = prc.lumitexel_size, min(prc.bounce_size, prc.lumitexel_size)
    t_n, t_m = paraboloid_grid(n).traced_count, paraboloid_grid(m).traced_count
    k = prc.record_neighbours
    texels, s = _pyramid_texels(prc)
    separate = m != n                       # with M = N the bounce records are the fine ones
    later = {
        "bounce_pairs": t_m * (_PAIR * k + 8) + t_m * _PAIR * k,
        "bounce_slots": t_m * _SLOT + 4 * m * m,
        "maps": _COLOR * (2 * n * n + s * s + 4 * m * m),
        "pyramids": _COLOR * texels,
    }
    setup = t_n * _FINE_SETUP if separate else 0
    return {
        "fine_records": t_n * (_FINE_KEPT + _PER_LIGHT_TERM * n_lights + (_TEXTURED if textured else 0)),
        "bounce_records": t_m * (_RECORD + _FOOTPRINT) if separate else t_n * (_RECORD - _FINE_KEPT),
        # What exists after the set-up (pairs, slots, maps), or the set-up's own temporaries: the larger.
        **(later if sum(later.values()) >= setup else {"fine_records_setup": setup}),
    }


def bytes_per_sample(prc, n_lights: int) -> dict:
    """Bytes each G-buffer subpixel sample needs, by component (module docstring table)."""
    zones = prc.overlap ** 2 * prc.spacing_neighbours
    return {
        "gbuffer": _RECORD + _LIGHT_SAMPLE * n_lights,
        "images": _COLOR * _STAGE_IMAGES,
        "splat_pairs": int(math.ceil(zones * (_PAIR + _PAIR_SETUP))) + 5,
    }


def fixed_bytes(prc, shadow_faces: int, shadow_resolution: int) -> dict:
    """Bytes independent of the cache and sample counts, or bounded by a block size (module docstring)."""
    queries = prc.caches * paraboloid_grid(min(prc.bounce_size, prc.lumitexel_size)).traced_count
    return {
        "shadow_maps": shadow_faces * shadow_resolution ** 2 * 4,
        "pair_chunk": _PAIR_CHUNK_BYTES,
        "query_block": min(_QUERY_BLOCK, queries) * _QUERY_BLOCK_BYTES,
        "grid_integration": _GRID_TEMP_BYTES,
    }


@dataclass(frozen=True)
class MemoryEstimate:
    """A cold start's planned memory: ``caches * per_cache + samples * per_sample + fixed`` bytes."""
    caches: int
    samples: int
    per_cache: int
    per_sample: int
    fixed: int
    components: dict

    @property
    def total(self) -> int:
        return self.caches * self.per_cache + self.samples * self.per_sample + self.fixed

    def as_dict(self) -> dict:
        return {**asdict(self), "total": self.total}


def estimate_bytes(prc, *, width: int, height: int, spp: int, n_lights: int, shadow_faces: int,
                   shadow_resolution: int = 256, textured: bool = False) -> MemoryEstimate:
    """The memory a cold start with these settings plans to use (no scene needed).

    Parameters
    ----------
    prc : approx.settings.PRCSettings
    width, height, spp : int
        Film size and subpixel samples per pixel.
    n_lights, shadow_faces : int
        Lights, and shadow-map faces of all of them (6 per point light, 1 per narrow spot).
    shadow_resolution : int
    textured : bool
        Whether some object has a texture.
    """
    pc, ps = bytes_per_cache(prc, n_lights, textured), bytes_per_sample(prc, n_lights)
    fx = fixed_bytes(prc, shadow_faces, shadow_resolution)
    return MemoryEstimate(caches=int(prc.caches), samples=int(width * height * spp), per_cache=sum(pc.values()),
                          per_sample=sum(ps.values()), fixed=sum(fx.values()),
                          components={"per_cache": pc, "per_sample": ps, "fixed": fx})


def _shadow_faces(scene_data, shadow) -> int:
    return sum(len(_faces_of(light, shadow)[1]) for light in scene_data.lights)


def estimate(scene_data, prc, settings=None) -> MemoryEstimate:
    """:func:`estimate_bytes` for a loaded scene (its film, lights) and the renderer's settings.

    Parameters
    ----------
    scene_data : approx.scene_data.SceneData
    prc : approx.settings.PRCSettings
    settings : approx.settings.ApproxSettings, optional
    """
    s = settings or ApproxSettings()
    return estimate_bytes(prc, width=scene_data.width, height=scene_data.height, spp=s.gbuffer.subpixel ** 2,
                          n_lights=len(scene_data.lights), shadow_faces=_shadow_faces(scene_data, s.shadow),
                          shadow_resolution=s.shadow.resolution,
                          textured=bool(scene_data.materials.textured.any()))


def _gib(b: float) -> str:
    return f"{b / 2 ** 30:.1f} GiB"


def check_memory(scene_data, prc, settings=None, *, available: int | None = None) -> MemoryEstimate:
    """Refuse, before anything is allocated, a cache count or resolution whose cold start would not fit.

    Raises
    ------
    matedit.core.errors.UserError
        Naming ``--caches`` (and the largest count that fits at this resolution) or, where even the
        per-sample memory does not fit, ``--res`` (and the largest square film that fits with these caches'
        minimum).

    Returns
    -------
    MemoryEstimate
        The estimate, when it fits.
    """
    est = estimate(scene_data, prc, settings)
    budget = int(SAFETY * (available_bytes() if available is None else available))
    if est.total <= budget:
        return est
    res = f"{scene_data.width}x{scene_data.height}"
    room = budget - est.fixed - est.samples * est.per_sample
    fit_caches = room // est.per_cache if room > 0 else 0
    if fit_caches >= 100:
        raise UserError(f"--caches {est.caches}",
                        f"the cold start at {res} needs about {_gib(est.total)} and {_gib(budget)} is available "
                        f"({est.per_cache // 1024} KiB per cache, approx.budget)",
                        f"use --caches {int(fit_caches)} or fewer, or a smaller --res")
    spp = est.samples // max(scene_data.width * scene_data.height, 1)
    few = min(est.caches, 1000)
    room_px = budget - est.fixed - few * est.per_cache
    side = int(math.sqrt(max(room_px, 0) / max(est.per_sample * spp, 1)))
    if side < 16:
        raise UserError(f"--res {res}", f"the cold start needs about {_gib(est.total)} and only {_gib(budget)} is "
                        "available, too little for even a small render", "free memory (other programs) and retry")
    raise UserError(f"--res {res}",
                    f"the cold start needs about {_gib(est.total)} and {_gib(budget)} is available "
                    f"({est.per_sample * spp} bytes per pixel, approx.budget)",
                    f"use --res {side}x{side} or smaller" + (f" with --caches {few}" if est.caches > few else ""))


def check_film_memory(scene_data, settings=None, *, available: int | None = None) -> int:
    """Refuse, before the G-buffer is traced, a film whose per-sample records (G-buffer, light samples, stage
    images: :func:`bytes_per_sample` without the caches' splat pairs) and shadow maps would not fit; the
    fast path without radiance caches (``direct``, ``shadow``, ``gbuffer``...). Returns the bytes planned.

    Raises
    ------
    matedit.core.errors.UserError
        Naming ``--res`` and the largest square film that fits.
    """
    s = settings or ApproxSettings()
    spp = s.gbuffer.subpixel ** 2
    n_lights = len(scene_data.lights)
    per_px = spp * (_RECORD + _LIGHT_SAMPLE * n_lights + _COLOR * _STAGE_IMAGES)
    fixed = _shadow_faces(scene_data, s.shadow) * s.shadow.resolution ** 2 * 4
    total = fixed + scene_data.width * scene_data.height * per_px
    budget = int(SAFETY * (available_bytes() if available is None else available))
    if total <= budget:
        return total
    side = int(math.sqrt(max(budget - fixed, 0) / per_px))
    raise UserError(f"--res {scene_data.width}x{scene_data.height}",
                    f"the fast path needs about {_gib(total)} and {_gib(budget)} is available ({per_px} bytes per "
                    "pixel, approx.budget)",
                    f"use --res {side}x{side} or smaller" if side >= 16 else "free memory (other programs) and retry")
