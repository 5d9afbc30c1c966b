"""matedit: paint-driven Phong material editing (Nguyen et al., Eurographics 2013).

Two layers of matedit live in this package; the renderers and the editor lie between them:

- :mod:`matedit.core` -- the foundation every other package uses (errors, image I/O, colour and the
  display transform, metrics, timing, provenance, the stage table, settings validation). It imports no
  other matedit package.
- ``reference`` <- ``approx`` <- ``edit`` -- the Mitsuba ground truth, the fast Dr.Jit path, the editor.
- :mod:`matedit.app` -- the applications a user meets (the ``matedit`` command line, ``compare``,
  ``bench``, ``report``); nothing imports them.

The layers are an import-linter contract (``pyproject.toml``, checked in CI by ``lint-imports``).
"""
__version__ = "0.1.0"
