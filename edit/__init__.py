"""edit/: paint strokes in, BRDF changes out (DESIGN.md sections 5-7), on the approx path.

After Nguyen et al. 2013: the user paints the colours a rendered scene should show; the editor finds the
spatially varying Phong BRDFs that show them. Modules, in the order an edit runs through them:

1. :mod:`edit.settings` -- :class:`~edit.settings.EditSettings` (and the propagation's ``Similarity``).
2. :mod:`edit.paint` -- paint input (RGBA image or stroke JSON) to a mask and target radiance.
3. :mod:`edit.session` -- :class:`~edit.session.EditSession`: the warm approx renderer, paint -> plans ->
   applied maps -> preview, and its timings.
4. :mod:`edit.direct` and :mod:`edit.solve` -- the direct edit: its plan, the per-pixel shading factors
   and the diffuse / specular / joint solves.
5. :mod:`edit.indirect` and :mod:`edit.records` -- the indirect edit: the wanted change spread over every
   source the lumitexels' hit records see, each solved like a direct edit.
6. :mod:`edit.propagate` -- edit samples and their similarity interpolation over a surface, by reach
   (local, object, material).
7. :mod:`edit.maps` -- the edited objects' maps (kd, ks, alpha; bitmaps, per-vertex values on a subdivision
   of coarse meshes): map points, values at the renderer's points, map writes.
8. :mod:`edit.results` -- what an edit produces (maps, per-object edits, the result of one paint).
9. :mod:`edit.scene_writer` -- the edited scene XML with its maps (EXR bitmaps or PLY vertex attributes, the
   subdivided mesh where there is one).
10. :mod:`edit.verify` -- Mitsuba re-render of the edited scene and the metrics.
11. :mod:`edit.strokes` -- the stroke log: strokes (paint, mode, reach, feather) and undos, checked whole.
12. :mod:`edit.editor` -- :class:`~edit.editor.Editor`: strokes applied in order on one warm session, exact
    undo, deterministic logs (what a studio holds).

``matedit edit`` (:mod:`matedit.app.edit_command`) drives them.
"""
