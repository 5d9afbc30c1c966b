"""The modified Phong BRDF (Lafortune & Willems 1994): shared maths and the Mitsuba ``phong`` plugin.

DESIGN.md section 3 fixes the model that every part of matedit uses::
    f(x, wi, wo) = kd(x)/pi + ks(x) (alpha(x) + 2) / (2 pi) max(0, wo . R(wi))^alpha(x)
    R(wi)        = 2 (n . wi) n - wi

This module is its one implementation:
- Pure Dr.Jit functions, free of any frame convention (the caller supplies cosines), vectorised and
  numerically safe for ``alpha`` up to 1e4: :func:`reflect`, :func:`phong_lobes`, :func:`phong_brdf`,
  :func:`specular_sampling_weight`, :func:`sample_phong_lobe`, :func:`phong_lobe_pdf`, :func:`phong_pdf`.
  The fast renderer (``approx/``) and the editor import these; they do not re-derive the formula.
- The Mitsuba BSDF plugin ``phong`` (class :class:`Phong`, created per variant by :func:`phong_class`
  and registered by :func:`register`), which evaluates the same functions in the local shading frame.
- :func:`parameter_ranges`, the bounds of ``kd``, ``ks``, ``kd + ks`` and ``alpha`` over a surface, which
  the scene validator checks against ``kd + ks <= 1`` and ``alpha > 0``.

References
----------
.. [1] E. P. Lafortune and Y. D. Willems, "Using the modified Phong reflectance model for physically
   based rendering", Report CW 197, Dept. of Computer Science, K.U. Leuven, 1994.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from matedit.core.errors import UserError

#: Plugin name in scene files: ``<bsdf type="phong">``.
PLUGIN_NAME = "phong"
#: Defaults of the plugin's parameters (grey, mildly glossy; kd + ks = 0.7 <= 1).
DEFAULT_KD = 0.5
DEFAULT_KS = 0.2
DEFAULT_ALPHA = 10.0

# Index of each lobe in the plugin's component list (Mitsuba's ``BSDFContext.component``).
DIFFUSE_COMPONENT = 0
GLOSSY_COMPONENT = 1


# ---------------------------------------------------------------------------------------------------
#  Shared maths (frame-agnostic, vectorised)
# ---------------------------------------------------------------------------------------------------

def reflect(w, n):
    """Mirror direction ``w`` about the normal ``n``: ``R(w) = 2 (n . w) n - w``.

    Parameters
    ----------
    w, n : mi.Vector3f
        Unit direction pointing away from the surface, and the unit normal (either orientation: the
        result does not depend on the sign of ``n``).

    Returns
    -------
    mi.Vector3f
        The mirror direction. In a local shading frame (``n = +z``) it is ``(-w.x, -w.y, w.z)``.
    """
    return 2.0 * dr.dot(n, w) * n - w


def _clamped_power(c, alpha):
    """``max(0, c)^alpha`` for ``alpha > 0`` without NaN or Inf.

    ``exp2(alpha log2 c)`` is evaluated on a value clamped to the smallest normal float, and the lanes
    with ``c <= 0`` are selected to 0: no ``0 * log(0)``, no Inf in the unselected branch (which also
    keeps reverse-mode gradients finite).
    """
    c_pos = dr.maximum(c, 0.0)
    safe = dr.maximum(c_pos, dr.smallest(type(c_pos)) if dr.is_array_v(c_pos) else 1.1754944e-38)
    return dr.select(c_pos > 0.0, dr.exp2(alpha * dr.log2(safe)), 0.0)


def phong_lobes(alpha, cos_r):
    """The two lobes of the BRDF as scalar factors, so that ``f = kd * diffuse + ks * specular``.

    For a fixed exponent the BRDF is linear in ``kd`` and ``ks``; the editor solves for them with these
    factors.

    Parameters
    ----------
    alpha : mi.Float or float
        Phong exponent, > 0.
    cos_r : mi.Float
        ``wo . R(wi)``, the cosine between the outgoing direction and the mirror direction of ``wi``.

    Returns
    -------
    diffuse : mi.Float
        ``1 / pi`` (broadcast to the width of ``cos_r``).
    specular : mi.Float
        ``(alpha + 2) / (2 pi) * max(0, cos_r)^alpha``; finite for any ``alpha`` in (0, 1e4] and any
        ``cos_r`` (0 where ``cos_r <= 0``).

    Notes
    -----
    Neither factor contains the same-side test of :func:`phong_brdf`; apply it (or call that function)
    where ``wi`` and ``wo`` may lie on opposite sides of the surface.

    References
    ----------
    Lafortune & Willems 1994, eq. for the normalised modified Phong BRDF.
    """
    specular = (alpha + 2.0) * (0.5 * dr.inv_pi) * _clamped_power(cos_r, alpha)
    if dr.is_array_v(specular):
        diffuse = dr.full(type(specular), dr.inv_pi, dr.width(specular))
    else:
        diffuse = dr.inv_pi
    return diffuse, specular


def phong_brdf(kd, ks, alpha, cos_theta_i, cos_theta_o, cos_r):
    """Value of the modified Phong BRDF ``f`` (no cosine factor).

    Parameters
    ----------
    kd, ks : mi.Color3f
        Diffuse and specular albedo (each in [0, 1], ``kd + ks <= 1`` for energy conservation).
    alpha : mi.Float
        Phong exponent, > 0.
    cos_theta_i, cos_theta_o : mi.Float
        ``n . wi`` and ``n . wo``; only their signs are used: the BRDF is two-sided (both faces reflect
        with the same parameters) and zero when ``wi`` and ``wo`` lie on opposite sides (no
        transmission) or either lies in the tangent plane.
    cos_r : mi.Float
        ``wo . R(wi)`` with ``R`` from :func:`reflect`.

    Returns
    -------
    mi.Color3f
        ``kd / pi + ks (alpha + 2) / (2 pi) max(0, cos_r)^alpha`` where ``wi`` and ``wo`` are on the same
        side, else 0.

    Examples
    --------
    >>> f = phong_brdf(kd, ks, alpha, mi.Frame3f.cos_theta(wi), mi.Frame3f.cos_theta(wo),
    ...                dr.dot(wo, reflect(wi, mi.Vector3f(0, 0, 1))))
    """
    diffuse, specular = phong_lobes(alpha, cos_r)
    same_side = cos_theta_i * cos_theta_o > 0.0
    return dr.select(same_side, kd * diffuse + ks * specular, 0.0)


def specular_sampling_weight(kd, ks):
    """Probability of sampling the Phong lobe rather than the cosine lobe.

    ``mean(ks) / (mean(kd) + mean(ks))``; 0.5 where both are 0 (any choice is right: ``f = 0``). The mean
    over channels, not the luminance, so that a saturated colour still gets its lobe sampled.

    Parameters
    ----------
    kd, ks : mi.Color3f
        Diffuse and specular albedo at the shading point.

    Returns
    -------
    mi.Float
        The weight, in [0, 1].
    """
    m_d = (kd[0] + kd[1] + kd[2]) * (1.0 / 3.0)
    m_s = (ks[0] + ks[1] + ks[2]) * (1.0 / 3.0)
    total = m_d + m_s
    return dr.select(total > 0.0, m_s / dr.maximum(total, 1e-30), 0.5)


def sample_phong_lobe(alpha, sample):
    """Sample a direction around ``+z`` with density ``(alpha + 1) / (2 pi) cos^alpha(theta)``.

    Inversion of the lobe's CDF: ``cos theta = u^(1 / (alpha + 1))``, ``phi = 2 pi v``. ``sin^2 theta`` is
    computed as ``-expm1(2 log(u) / (alpha + 1))`` (series near 0), so that lobes with ``alpha = 1e4``,
    whose directions all have ``cos theta`` within 1e-3 of 1, keep their shape in float32.

    Parameters
    ----------
    alpha : mi.Float
        Phong exponent, > 0.
    sample : mi.Point2f
        Uniform variates in ``[0, 1)^2``.

    Returns
    -------
    mi.Vector3f
        Unit direction in the lobe's frame (``+z`` = lobe axis, e.g. ``R(wi)``); its density over solid
        angle is :func:`phong_lobe_pdf` of its z component. It may point below the surface once rotated.
    """
    u = dr.maximum(sample[0], dr.smallest(type(sample[0])))
    t = dr.log(u) / (alpha + 1.0)                   # log(cos theta) <= 0
    x = 2.0 * t                                     # log(cos^2 theta)
    sin2_series = -x * (1.0 + x * (0.5 + x * (1.0 / 6.0)))   # 1 - e^x, |x| small
    sin2 = dr.select(x > -1e-2, sin2_series, 1.0 - dr.exp(x))
    cos_theta = dr.exp(t)
    sin_theta = dr.safe_sqrt(sin2)
    sin_phi, cos_phi = dr.sincos(dr.two_pi * sample[1])
    return mi.Vector3f(cos_phi * sin_theta, sin_phi * sin_theta, cos_theta)


def phong_lobe_pdf(alpha, cos_r):
    """Solid-angle density of :func:`sample_phong_lobe`: ``(alpha + 1) / (2 pi) max(0, cos_r)^alpha``.

    Parameters
    ----------
    alpha : mi.Float
        Phong exponent, > 0.
    cos_r : mi.Float
        Cosine between the direction and the lobe axis.

    Returns
    -------
    mi.Float
        The density (normalised over the whole sphere, not renormalised to the hemisphere).
    """
    return (alpha + 1.0) * (0.5 * dr.inv_pi) * _clamped_power(cos_r, alpha)


def phong_pdf(specular_weight, alpha, cos_theta_i, cos_theta_o, cos_r):
    """Solid-angle density of the plugin's sampling: cosine hemisphere and Phong lobe, mixed.

    ``(1 - w) |cos_theta_o| / pi + w (alpha + 1) / (2 pi) max(0, cos_r)^alpha`` where ``wi`` and ``wo`` lie
    on the same side, else 0 (lobe samples that leave the hemisphere are rejected by the sampler with
    weight 0, so the density of accepted samples is exactly this, unnormalised).

    Parameters
    ----------
    specular_weight : mi.Float
        Probability of choosing the Phong lobe (:func:`specular_sampling_weight`).
    alpha : mi.Float
        Phong exponent, > 0.
    cos_theta_i, cos_theta_o, cos_r : mi.Float
        As in :func:`phong_brdf`.

    Returns
    -------
    mi.Float
        The density.
    """
    same_side = cos_theta_i * cos_theta_o > 0.0
    pdf = ((1.0 - specular_weight) * dr.inv_pi * dr.abs(cos_theta_o)
           + specular_weight * phong_lobe_pdf(alpha, cos_r))
    return dr.select(same_side, pdf, 0.0)


# ---------------------------------------------------------------------------------------------------
#  The Mitsuba plugin
# ---------------------------------------------------------------------------------------------------

_CLASSES: dict[str, type] = {}
#: Names accepted by ``Phong.eval_attribute*``; also its texture attributes.
_ATTRIBUTES = ("kd", "ks", "alpha")


def _reflect_local(w):
    """:func:`reflect` about the local shading normal ``+z``."""
    return mi.Vector3f(-w.x, -w.y, w.z)


def _define_phong_class() -> type:
    """Create the :class:`Phong` class for the current variant (Mitsuba's Python classes bind to it)."""

    class Phong(mi.BSDF):
        """Two-sided modified Phong BRDF (DESIGN.md section 3), as a Mitsuba 3 BSDF plugin ``phong``.

        Parameters (scene file)
        -----------------------
        kd : texture or rgb or float, default 0.5
            Diffuse albedo, in [0, 1].
        ks : texture or rgb or float, default 0.2
            Specular albedo, in [0, 1]; ``kd + ks <= 1`` per channel (checked by the scene validator).
        alpha : texture or float, default 10
            Phong exponent, > 0 (a single-channel texture; an RGB one is read as its luminance).

        A texture is a constant (``<rgb name="kd" value="..."/>``, ``<float name="alpha" .../>``), a
        ``bitmap`` over the UVs or a ``mesh_attribute`` per vertex or face. The textures are kept as
        attributes ``kd``, ``ks`` and ``alpha``; ``mi.traverse`` exposes their parameters as
        ``<id>.kd.value``, ``<id>.kd.data``, ... Components: 0 = diffuse, 1 = glossy reflection, both
        on the front and back side. ``eval`` returns ``f |cos theta_o|`` in the local frame, like every
        Mitsuba BSDF; see :func:`phong_brdf` and :func:`phong_pdf` for the maths.

        At hits of several shapes (a ``BSDFPtr``, ``si.bsdf()``) the parameters are read by vectorised
        calls: ``eval_attribute_3("kd", si)``, ``eval_attribute_3("ks", si)``,
        ``eval_attribute_1("alpha", si)``; ``eval_diffuse_reflectance`` returns ``kd``.
        """

        def __init__(self, props: mi.Properties):
            mi.BSDF.__init__(self, props)
            self.kd = props.get_texture("kd", DEFAULT_KD)
            self.ks = props.get_texture("ks", DEFAULT_KS)
            # Unbounded: exponents are not reflectances (Mitsuba refuses RGB reflectances above 1).
            self.alpha = props.get_unbounded_texture("alpha", DEFAULT_ALPHA)
            sides = mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide
            self.m_components = [mi.BSDFFlags.DiffuseReflection | sides,
                                 mi.BSDFFlags.GlossyReflection | sides]
            self.m_flags = self.m_components[DIFFUSE_COMPONENT] | self.m_components[GLOSSY_COMPONENT]

        # -- parameters -------------------------------------------------------------------------------

        def _parameters(self, ctx, si, active):
            """kd, ks (zeroed for lobes the context excludes) and alpha at ``si``."""
            kd = self.kd.eval(si, active)
            ks = self.ks.eval(si, active)
            alpha = self.alpha.eval_1(si, active)
            if not ctx.is_enabled(mi.BSDFFlags.DiffuseReflection, DIFFUSE_COMPONENT):
                kd = dr.zeros(type(kd))
            if not ctx.is_enabled(mi.BSDFFlags.GlossyReflection, GLOSSY_COMPONENT):
                ks = dr.zeros(type(ks))
            return kd, ks, alpha

        def _eval_pdf(self, kd, ks, alpha, wi, wo, active):
            """``f |cos theta_o|`` and the sampling density, from parameters already evaluated."""
            cos_theta_i = mi.Frame3f.cos_theta(wi)
            cos_theta_o = mi.Frame3f.cos_theta(wo)
            # R(wi) is the same for both faces, so two-sidedness needs no flip here.
            cos_r = dr.dot(wo, _reflect_local(wi))
            value = phong_brdf(kd, ks, alpha, cos_theta_i, cos_theta_o, cos_r) * dr.abs(cos_theta_o)
            pdf = phong_pdf(specular_sampling_weight(kd, ks), alpha, cos_theta_i, cos_theta_o, cos_r)
            return dr.select(active, value, 0.0), dr.select(active, pdf, 0.0)

        # -- BSDF interface (see mi.BSDF) -------------------------------------------------------------

        def eval(self, ctx, si, wo, active=True):
            kd, ks, alpha = self._parameters(ctx, si, active)
            return self._eval_pdf(kd, ks, alpha, si.wi, wo, active)[0]

        def pdf(self, ctx, si, wo, active=True):
            kd, ks, alpha = self._parameters(ctx, si, active)
            return self._eval_pdf(kd, ks, alpha, si.wi, wo, active)[1]

        def eval_pdf(self, ctx, si, wo, active=True):
            kd, ks, alpha = self._parameters(ctx, si, active)
            return self._eval_pdf(kd, ks, alpha, si.wi, wo, active)

        def sample(self, ctx, si, sample1, sample2, active=True):
            kd, ks, alpha = self._parameters(ctx, si, active)
            wi = si.wi
            cos_theta_i = mi.Frame3f.cos_theta(wi)
            active = active & (cos_theta_i != 0.0)

            # Sample on the side of wi: mirror to the upper hemisphere and back.
            flip = cos_theta_i < 0.0
            wi_up = mi.Vector3f(wi.x, wi.y, dr.abs(wi.z))
            choose_glossy = sample1 < specular_sampling_weight(kd, ks)
            wo_diffuse = mi.warp.square_to_cosine_hemisphere(sample2)
            wo_glossy = mi.Frame3f(_reflect_local(wi_up)).to_world(sample_phong_lobe(alpha, sample2))
            wo_up = dr.select(choose_glossy, wo_glossy, wo_diffuse)
            wo = mi.Vector3f(wo_up.x, wo_up.y, dr.select(flip, -wo_up.z, wo_up.z))

            # Glossy samples below the surface get pdf 0 and weight 0 (rejected, not renormalised).
            value, pdf = self._eval_pdf(kd, ks, alpha, wi, wo, active)
            bs = dr.zeros(mi.BSDFSample3f)
            bs.wo = wo
            bs.pdf = pdf
            bs.eta = 1.0
            bs.sampled_component = dr.select(choose_glossy, mi.UInt32(GLOSSY_COMPONENT),
                                             mi.UInt32(DIFFUSE_COMPONENT))
            bs.sampled_type = dr.select(choose_glossy, mi.UInt32(+mi.BSDFFlags.GlossyReflection),
                                        mi.UInt32(+mi.BSDFFlags.DiffuseReflection))
            weight = dr.select(active & (pdf > 0.0), value / dr.maximum(pdf, 1e-30), 0.0)
            return bs, weight

        def eval_diffuse_reflectance(self, si, active=True):
            return self.kd.eval(si, active)

        # Attributes "kd", "ks", "alpha" at a hit, through vectorised calls on a BSDFPtr
        # (``si.bsdf().eval_attribute_3("kd", si)``): how a reference integrator writes parameter AOVs.

        def has_attribute(self, name, active=True):
            return name in _ATTRIBUTES

        def eval_attribute(self, name, si, active=True):
            return self._attribute(name).eval(si, active)

        def eval_attribute_1(self, name, si, active=True):
            return self._attribute(name).eval_1(si, active)

        def eval_attribute_3(self, name, si, active=True):
            return self._attribute(name).eval_3(si, active)

        def _attribute(self, name):
            if name not in _ATTRIBUTES:
                raise KeyError(f"phong has no attribute {name!r} (it has {', '.join(_ATTRIBUTES)})")
            return getattr(self, name)

        # -- parameters for mi.traverse ---------------------------------------------------------------

        def traverse(self, callback):
            callback.put("kd", self.kd, mi.ParamFlags.Differentiable)
            callback.put("ks", self.ks, mi.ParamFlags.Differentiable)
            callback.put("alpha", self.alpha, mi.ParamFlags.Differentiable)

        def parameters_changed(self, keys):
            # Nothing is precomputed from kd, ks, alpha: the textures update themselves.
            pass

        def to_string(self):
            def indent(obj):
                return str(obj).replace("\n", "\n  ")
            return (f"Phong[\n  kd = {indent(self.kd)},\n  ks = {indent(self.ks)},\n"
                    f"  alpha = {indent(self.alpha)}\n]")

    return Phong


def phong_class() -> type:
    """The :class:`Phong` plugin class of the current Mitsuba variant (created on first use).

    Returns
    -------
    type
        A subclass of ``mi.BSDF`` of the current variant; ``isinstance(shape.bsdf(), phong_class())``
        tells whether a loaded BSDF is ours.

    Raises
    ------
    RuntimeError
        When no variant is set, or it is a scalar one (Python plugins need a JIT variant here).
    """
    variant = mi.variant()
    if variant is None or variant.startswith("scalar"):
        raise RuntimeError(f"reference.phong needs a JIT variant (llvm_ad_rgb, cuda_ad_rgb), not {variant}")
    if variant not in _CLASSES:
        _CLASSES[variant] = _define_phong_class()
    return _CLASSES[variant]


def register() -> None:
    """Register the plugin ``phong`` for the current variant (idempotent; once per variant)."""
    cls = phong_class()
    mi.register_bsdf(PLUGIN_NAME, lambda props: cls(props))


def is_phong(bsdf) -> bool:
    """Whether ``bsdf`` is an instance of our plugin (of any variant)."""
    return isinstance(bsdf, tuple(_CLASSES.values()))


def __getattr__(name):
    # ``reference.phong.Phong`` is the class of the current variant.
    if name == "Phong":
        return phong_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# ---------------------------------------------------------------------------------------------------
#  Parameter ranges, for the scene validator
# ---------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ParameterRanges:
    """Bounds of the Phong parameters over one surface.

    The bounds are taken over the values that define the textures: the constant, every texel of a
    bitmap, every vertex (or face) value of a mesh attribute, each as the plugin evaluates it (scale
    applied, 8-bit sRGB decoded). Interpolation (bilinear, barycentric) is a convex combination, so no
    point of the surface lies outside them.

    Attributes
    ----------
    kd_min, kd_max, ks_min, ks_max : numpy.ndarray
        Per channel (R, G, B), shape (3,).
    sum_max : numpy.ndarray
        Per channel upper bound of ``kd + ks``, shape (3,), added in float32 as the renderers add them
        (so 0.4 + 0.6 gives exactly 1; a validator may still allow a few ulps, e.g. ``<= 1 + 1e-6``).
        Exact (the maximum over the defining values of the sum) when ``sum_exact``; otherwise
        ``kd_max + ks_max``, a bound that can exceed the true maximum (kd and ks are on different
        grids, e.g. bitmaps of different resolutions).
    sum_exact : bool
        Whether ``sum_max`` is attained.
    alpha_min, alpha_max : float
        Range of the exponent.
    """
    kd_min: np.ndarray
    kd_max: np.ndarray
    ks_min: np.ndarray
    ks_max: np.ndarray
    sum_max: np.ndarray
    sum_exact: bool
    alpha_min: float
    alpha_max: float


def _texture_values(texture, name: str, where: str, shape, channels: int):
    """Values defining ``texture`` as an (N, channels) array, and a key naming the grid they lie on."""
    params = mi.traverse(texture)
    if "data" in params and "to_uv" in params:            # bitmap
        height, width = params["data"].shape[:2]
        to_uv = params["to_uv"]
        # Texel centres (u along a row, v down the rows), mapped back to surface UVs.
        j, i = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
        uv_tex = np.stack([((i + 0.5) / width).ravel(), ((j + 0.5) / height).ravel()])
        # (Not to_uv.inverse(): on the traversed transform it drops the translation, Mitsuba 3.9.)
        from_uv = np.linalg.inv(np.array(to_uv.matrix, dtype=np.float64))
        uv = from_uv[:2, :2] @ uv_tex + from_uv[:2, 2:]
        si = dr.zeros(mi.SurfaceInteraction3f, uv.shape[1])
        si.uv = mi.Point2f(uv.astype(np.float32))
        key = ("texels", height, width, np.array(to_uv.matrix).tobytes())
        return _eval_texture(texture, si, channels), key

    if texture.class_name() == "MeshAttribute":
        if shape is None or not isinstance(shape, mi.Mesh):
            raise UserError(where, f"{name} is a mesh_attribute texture on a shape that is not a mesh",
                            "use mesh_attribute only on obj/ply meshes, or use a bitmap or constant")
        # Every corner of every face: vertex attributes interpolate linearly in between, face
        # attributes are constant per face.
        corner = dr.arange(mi.UInt32, 3 * shape.face_count())
        si = dr.zeros(mi.SurfaceInteraction3f, dr.width(corner))
        si.shape = mi.ShapePtr(shape)
        si.prim_index = corner // 3
        si.p = shape.vertex_position(dr.gather(mi.UInt32, shape.faces_buffer(), corner))
        return _eval_texture(texture, si, channels), ("corners", id(shape))

    # (MeshAttribute reports is_spatially_varying() == False, hence this test comes last.)
    if not texture.is_spatially_varying():
        si = dr.zeros(mi.SurfaceInteraction3f, 1)
        return _eval_texture(texture, si, channels), ("constant",)

    raise UserError(where, f"{name} is a '{texture.class_name()}' texture",
                    "use a constant, a bitmap or a mesh_attribute texture")


def _eval_texture(texture, si, channels: int) -> np.ndarray:
    if channels == 1:
        return np.asarray(texture.eval_1(si), dtype=np.float64).reshape(-1, 1)
    return np.asarray(texture.eval(si), dtype=np.float64).reshape(3, -1).T


def parameter_ranges(bsdf, shape=None, *, where: str | None = None) -> ParameterRanges:
    """Bounds of ``kd``, ``ks``, ``kd + ks`` and ``alpha`` of a ``phong`` BSDF over a surface.

    Parameters
    ----------
    bsdf : Phong
        A loaded ``phong`` BSDF.
    shape : mi.Shape, optional
        The shape it is attached to; required when a parameter is a ``mesh_attribute`` (its values live
        on the mesh). A BSDF shared by several shapes is checked once per shape.
    where : str, optional
        What to name in a :class:`UserError` (e.g. ``scene.xml:12``); default the BSDF element.

    Returns
    -------
    ParameterRanges
        The bounds; see there for what "bound" means for each field.

    Raises
    ------
    UserError
        For a texture type other than constant, ``bitmap`` or ``mesh_attribute``, or a
        ``mesh_attribute`` without a mesh.

    Examples
    --------
    >>> r = parameter_ranges(shape.bsdf(), shape)
    >>> bool((r.sum_max <= 1).all() and r.alpha_min > 0)
    True
    """
    where = where or f"<bsdf type=\"phong\" id=\"{bsdf.id()}\">"
    kd, kd_key = _texture_values(bsdf.kd, "kd", where, shape, 3)
    ks, ks_key = _texture_values(bsdf.ks, "ks", where, shape, 3)
    alpha, _ = _texture_values(bsdf.alpha, "alpha", where, shape, 1)

    # Sums in float32, as the renderers add them: 0.4 + 0.6 is then 1, not 1 + 3e-8.
    kd32, ks32 = kd.astype(np.float32), ks.astype(np.float32)
    sum_exact = kd_key == ks_key or "constant" in (kd_key[0], ks_key[0])
    if sum_exact:
        sum_max = (kd32 + ks32).max(axis=0)               # same grid (or one constant): broadcast
    else:
        sum_max = kd32.max(axis=0) + ks32.max(axis=0)
    return ParameterRanges(kd_min=kd.min(axis=0), kd_max=kd.max(axis=0),
                           ks_min=ks.min(axis=0), ks_max=ks.max(axis=0),
                           sum_max=sum_max.astype(np.float64), sum_exact=bool(sum_exact),
                           alpha_min=float(alpha.min()), alpha_max=float(alpha.max()))
