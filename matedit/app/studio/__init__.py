"""``matedit studio``: paint on the rendering in a browser and see the edit, live (docs/studio.md).

:mod:`.state` holds the editor a studio keeps warm, :mod:`.protocol` the WebSocket messages and frames,
:mod:`.server` the Starlette app and the solve thread, :mod:`.verify` the Mitsuba check while painting, and
``static/`` the page. Nothing here is imported by the layers below the applications.
"""
