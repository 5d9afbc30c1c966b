"""approx/: the fast path, in Dr.Jit -- read top-down, the modules are the method (DESIGN.md section 4).

Pipeline, in order:
1. :mod:`approx.settings` -- typed settings of every stage, with documented defaults.
2. :mod:`approx.scene_data` -- what the fast path reads from a loaded scene once: sensor, objects and their
   ids, lights; :mod:`approx.materials` -- the per-object Phong material table that edits change;
   :mod:`approx.camera` -- the sensor's projection onto the screen, for everything that projects.
3. :mod:`approx.surface` -- :class:`~approx.surface.SurfacePoints`, the hit record all stages shade.
4. :mod:`approx.gbuffer` -- stage ``gbuffer``: the camera's subpixel samples.
5. :mod:`approx.shadowmap` -- stage ``shadow``: cube / spot shadow maps by ray casting from the lights,
   looked up with slope-scaled bias and percentage-closer filtering.
6. :mod:`approx.direct` -- stage ``direct``: Phong from every delta light, shadowed by the maps, split into
   cached light samples and BRDF-only shading.
7. Translucent objects (stage ``translucent``): :mod:`approx.dipole` -- the diffusion profiles;
   :mod:`approx.translucent_medium` -- the objects' media; :mod:`approx.irradiance_samples` -- where light
   enters them, and how much; :mod:`approx.translucent_hierarchy` -- the samples' clusters and distance
   bands; :mod:`approx.translucent_kernel` -- the cluster -> profile -> scatter kernel;
   :mod:`approx.translucent_screen` -- the multiresolution screen splats; :mod:`approx.translucent_lookup`
   -- the same light at arbitrary surface points; :mod:`approx.translucent` -- the renderer composing them.
8. :mod:`approx.pipeline` -- :class:`~approx.pipeline.ApproxRenderer`, the stages chained and cached, with
   material edits that re-shade without tracing or compiling; :mod:`matedit.core.timing` times them honestly.
9. Pre-convolved radiance caching (stages ``lumitexel``, ``preconvolved``, ``indirect1``, ``indirect``,
   ``full``): :mod:`approx.caches` -- placement and validity of the caches; :mod:`approx.paraboloid` -- the
   maps' layout; :mod:`approx.lumitexel` -- the caches' incident light, traced, re-shaded and iterated;
   :mod:`approx.preconvolve` -- its Phong-lobe MIP levels; :mod:`approx.splat` -- the caches splatted onto
   the screen; :mod:`approx.translucent_gi` -- translucent objects inside that global illumination;
   :mod:`approx.prc` -- :class:`~approx.prc.PRCRenderer`, the caching stages chained and cached.

Ground truth for each stage lives in ``reference/``; :mod:`matedit.app.compare` compares the two.

Importing this package imports no Dr.Jit or Mitsuba; the modules do (call ``reference.use_variant()`` first).
"""
