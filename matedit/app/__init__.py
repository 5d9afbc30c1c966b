"""The application layer: what a user runs. Nothing imports it.

``cli`` (the ``matedit`` entry point; ``render`` and ``compare``), ``options`` and ``outputs`` (what the
sub-commands share), ``compare`` (one stage against its ground truth), ``edit_command`` (``matedit edit``),
``bench`` (``matedit bench``), ``report`` (``matedit report``).
"""
