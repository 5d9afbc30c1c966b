"""The foundation layer of matedit: what every renderer, the editor and every application share.

=================  ==============================================================================
``errors``         :class:`~matedit.core.errors.UserError`: a bad input, its fix, exit status 2
``imageio``        EXR/PNG/JSON, written atomically and all-or-none
``color``          linear Rec.709 <-> display sRGB (DESIGN.md section 5)
``metrics``        relMSE, RMSE, SSIM, FLIP, Delta E 2000, error-map images
``timing``         stage timers and Dr.Jit kernel counting
``provenance``     what every output's JSON sidecar says about the machine and the code
``stages``         the stage table of DESIGN.md section 4 (one home of every stage list)
``settings``       the one way settings dataclasses validate themselves
=================  ==============================================================================

It imports no other matedit package (``pyproject.toml``'s import-linter contract).
"""
