"""edit/: paint strokes in, BRDF changes out (DESIGN.md sections 5-7), on the approx path.

Modules, in the order an edit runs through them:
1. :mod:`edit.paint` -- paint input (RGBA image or stroke JSON) to a mask and target radiance.
2. :mod:`edit.session` -- :class:`~edit.session.EditSession`: the warm approx renderer, paint -> edit -> preview.
3. :mod:`edit.solve` -- the direct edit: per-pixel shading factors and the diffuse/specular solves.
4. :mod:`edit.indirect` -- the indirect edit: the wanted change pushed through the lumitexel hit records.
5. :mod:`edit.propagate` -- edit samples and their similarity interpolation over a surface.
6. :mod:`edit.scene_writer` -- the edited scene XML with its maps (EXR bitmaps or PLY vertex attributes).
7. :mod:`edit.verify` -- Mitsuba re-render of the edited scene and the metrics.
8. :mod:`matedit.app.edit_command` -- ``matedit edit``.
"""
