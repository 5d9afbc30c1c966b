"""approx/: the fast path, in Dr.Jit -- read top-down, the modules are the method (DESIGN.md section 4).

Pipeline, in order:
1. :mod:`approx.settings` -- typed settings of every stage, with documented defaults.
2. :mod:`approx.scene_data` -- what the fast path reads from a loaded scene once: sensor, objects and their
   ids, lights; :mod:`approx.materials` -- the per-object Phong material table that edits change.
3. :mod:`approx.surface` -- :class:`~approx.surface.SurfacePoints`, the hit record all stages shade.
4. :mod:`approx.gbuffer` -- stage ``gbuffer``: the camera's subpixel samples.
5. :mod:`approx.shadowmap` -- stage ``shadow``: cube / spot shadow maps by ray casting from the lights,
   looked up with slope-scaled bias and percentage-closer filtering.
6. :mod:`approx.direct` -- stage ``direct``: Phong from every delta light, shadowed by the maps, split into
   cached light samples and BRDF-only shading.
7. :mod:`approx.pipeline` -- :class:`~approx.pipeline.ApproxRenderer`, the stages chained and cached, with
   material edits that re-shade without tracing or compiling; :mod:`matedit.core.timing` times them honestly.

Later issues add, after ``direct``: radiance caches and lumitexels, pre-convolution, splatting, translucency.
Ground truth for each stage lives in ``reference/``; :mod:`matedit.app.compare` compares the two.

Importing this package imports no Dr.Jit or Mitsuba; the modules do (call ``reference.use_variant()`` first).
"""
